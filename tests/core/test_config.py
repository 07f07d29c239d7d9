import dataclasses

import pytest

from mocap.core.run.config import DEFAULT_CONFIG_PATH, load_config, section_types
from mocap.core.config import parse_override
from mocap.core.errors import ConfigError


def test_default_file_equals_dataclass_defaults():
    """mocap.toml documents every key with exactly the code's default value."""
    import tomllib

    data = tomllib.loads(DEFAULT_CONFIG_PATH.read_text())
    cfg = load_config()
    for name, cls in section_types().items():
        assert name in data, f"mocap.toml has no [{name}] section"
        fields = {f.name for f in dataclasses.fields(cls)}
        assert set(data[name]) == fields, f"[{name}] keys differ from {cls.__name__}"
        assert cfg.section(name) == cls(), f"[{name}] values differ from {cls.__name__} defaults"


def test_override_and_types(tmp_path):
    cfg = load_config(overrides=["take.start=5", "take.truncate=true", ("take", "fps", 60)])
    assert cfg.take.start == 5 and cfg.take.truncate is True and cfg.take.fps == 60.0
    assert parse_override("take.up_axis=y") == ("take", "up_axis", "y")


@pytest.mark.parametrize("text,needle", [
    ("[take]\nfsp = 30\n", "unknown key(s) fsp"),
    ("[takes]\n", "unknown section(s) [takes]"),
    ("[take]\nstart = 'zero'\n", "expected an integer"),
    ("[take]\nstart = -3\n", "start must be >= 0"),
    ("[take]\nstart = [\n", "not valid TOML"),
    ("[take]\nup_axis = 'x'\n", "up_axis"),
])
def test_bad_config_rejected_with_message(tmp_path, text, needle):
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert needle in str(e.value)
    assert "bad.toml" in str(e.value) or "take" in str(e.value)


def test_bad_override_rejected():
    with pytest.raises(ConfigError, match="section.key=value"):
        load_config(overrides=["start=3"])
    with pytest.raises(ConfigError, match="unknown section"):
        load_config(overrides=["nope.x=1"])
    with pytest.raises(ConfigError, match="does not exist"):
        load_config("/nonexistent/mocap.toml")

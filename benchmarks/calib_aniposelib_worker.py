"""aniposelib's rig calibration on our board detections (runs in build/venv-anipose).

    python calib_aniposelib_worker.py IN.json OUT.json

``IN.json``: ``{"names": [...], "sizes": [[w, h], ...], "board": {"squares_x", "squares_y",
"square_m", "marker_m", "dict_size"}, "rows": [[{"frame": f, "ids": [...], "uv": [[u, v],
...]}, ...] per camera]}`` -- the ChArUco corners our detector found (the same for both
calibrations, so the comparison is of the calibration, not of the detector).  Runs
``CameraGroup.calibrate_rows`` with aniposelib's defaults (its initial intrinsics from
``cv2.initCameraMatrix2D``, its spanning-tree extrinsics and its iterative robust bundle
adjustment) and writes ``OUT.json``: ``{"cameras": [{"name", "matrix", "dist", "rvec",
"tvec"}], "error", "seconds", "versions"}``.  This file imports only aniposelib, numpy and
cv2 (that venv's opencv-contrib-python), never the project.
"""
import json
import sys
import time

import numpy as np


def main(src, dst):
    import cv2
    import aniposelib
    from aniposelib.boards import CharucoBoard
    from aniposelib.cameras import CameraGroup

    spec = json.loads(open(src).read())
    b = spec["board"]
    board = CharucoBoard(b["squares_x"], b["squares_y"], b["square_m"], b["marker_m"],
                         marker_bits=b["marker_bits"], dict_size=b["dict_size"])
    group = CameraGroup.from_names(spec["names"])
    for cam, size in zip(group.cameras, spec["sizes"]):
        cam.set_size(tuple(size))
    rows = []
    for cam_rows in spec["rows"]:
        rows.append([{"framenum": (0, int(r["frame"])),
                      "corners": np.array(r["uv"], np.float32).reshape(-1, 1, 2),
                      "ids": np.array(r["ids"], np.int32).reshape(-1, 1)} for r in cam_rows])
    t0 = time.perf_counter()
    error = group.calibrate_rows(rows, board, init_intrinsics=True, init_extrinsics=True, verbose=False)
    seconds = time.perf_counter() - t0
    cams = [{"name": c.get_name(), "matrix": np.asarray(c.get_camera_matrix()).tolist(),
             "dist": np.asarray(c.get_distortions()).ravel().tolist(),
             "rvec": np.asarray(c.get_rotation()).ravel().tolist(),
             "tvec": np.asarray(c.get_translation()).ravel().tolist()} for c in group.cameras]
    with open(dst, "w") as f:
        json.dump({"cameras": cams, "error": float(error), "seconds": seconds,
                   "versions": {"aniposelib": getattr(aniposelib, "__version__", "?"), "opencv": cv2.__version__}}, f)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])

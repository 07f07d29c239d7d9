"""The pipeline, top to bottom: the configuration of every stage, one take through all
stages with checkpoints and resume, the demo, batches of takes.  Everything above
this imports from here; nothing below imports it.
"""

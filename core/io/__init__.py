"""Reading and writing: cameras and calibration files, take folders and their frames,
joint and image files.  Takes file paths, gives arrays and small dataclasses.
"""

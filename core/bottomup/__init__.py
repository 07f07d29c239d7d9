"""Bottom-up segmentation and registration (paper Section 3, first part): the voxels'
Laplacian eigenspace, the articulated chains found in it, and a skeleton registered to
the body graph.  Takes voxels, gives labelled voxels and a skeleton per frame.
"""

"""From images to a voxel body (paper Section 4, first part): background models,
silhouettes, the voxel visual hull and the subject's part of it.  Takes a prepared
take's images, gives masks and voxels.
"""

"""Pose tracking (paper Section 5): predict each frame with pixel displacements, correct
with silhouettes and motion residues; confidence, re-initialisation, girth refinement,
quality and reports.  Takes a prepared take and a body model, gives poses per frame.
"""

"""The body model (paper Section 2): tapered super-quadric segments on a kinematic tree,
poses, anthropometric priors, rendering into cameras, synthetic takes.
"""

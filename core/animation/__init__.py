"""From poses to animation: smoothing, foot contacts, Blender's armature conventions and
retargeting onto another rig.  Takes poses, gives filtered poses and bone channels.
"""

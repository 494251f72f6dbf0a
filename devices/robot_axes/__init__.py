"""The robot TCP axis pair (CiA 402 multi-axis node, kind ``robot_axes``)."""

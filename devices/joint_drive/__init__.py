"""Rotary joint drive (CiA 402 cyclic synchronous torque), nodes 8 and 9 by default."""

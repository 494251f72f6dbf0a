"""The PWM BLDC linear-motor drive (CiA 402)."""

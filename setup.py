"""Build of the optional C kernels (the metadata is pyproject.toml's).

``devices.bldc._pwm`` is the BLDC drive's PWM kernel (devices/bldc/_pwm.c, the compiled
form of devices/bldc/pwm.py); ``devices.plants._two_link_arm`` the two-link arm's RK4
sub-steps (devices/plants/_two_link_arm.c, of devices/plants/two_link_arm.rk4_steps).
Each is optional: without a C compiler or Python's headers
the install warns and the drive runs the pure-Python form, with the same bits. The flags
keep the float operations exactly as written (no FMA contraction, no fast-math, no
-march): the kernel must give the Python form's bits on every CPU.
"""

from setuptools import Extension, setup

setup(
    ext_modules=[
        Extension(
            "devices.bldc._pwm",
            ["devices/bldc/_pwm.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        ),
        Extension(
            "devices.plants._two_link_arm",
            ["devices/plants/_two_link_arm.c"],
            extra_compile_args=["-O2", "-ffp-contract=off", "-fno-fast-math"],
            optional=True,
        ),
    ]
)

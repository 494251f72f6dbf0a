"""The JR3 force/torque sensor on its Mbed JR3-to-CAN bridge (a dialect of its own, not CANopen)."""

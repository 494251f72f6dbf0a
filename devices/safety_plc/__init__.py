"""The safety PLC of the human-robot cell (CANopen Safety)."""

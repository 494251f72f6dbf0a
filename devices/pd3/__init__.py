"""The Nitta PD3 sensor-array DAQ (CiA 404)."""

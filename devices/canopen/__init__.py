"""CANopen device base: object store, SDO server, PDO engine, NMT node."""

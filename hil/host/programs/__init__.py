"""Host programs of the scenarios (they use drivers and controllers only)."""

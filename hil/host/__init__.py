"""Host wing: the host loop, bus budgets, host programs (drivers and controllers only)."""

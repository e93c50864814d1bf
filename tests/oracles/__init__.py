"""Independent references used only by the tests (test-only dependencies)."""

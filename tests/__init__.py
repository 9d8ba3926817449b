"""taskctl tests; a package so that tests/hw, tests/behaviors do not shadow the real packages."""

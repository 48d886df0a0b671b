"""hero-sitl: the running simulator (vehicle, clock, configuration, CLI)."""

"""Co-simulation master for the plant and controller FMUs."""

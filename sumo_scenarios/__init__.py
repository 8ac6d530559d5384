"""sumo_scenarios."""

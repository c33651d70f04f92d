"""Optional integrations with other simulators (each needs its extra: thrusttrack[basilisk], thrusttrack[rotorpy])."""

"""Supervision over zenoh: the bus, its payload schemas, operator commands, watch, bridge."""

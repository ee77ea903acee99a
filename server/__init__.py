"""Skyring ground station (DESIGN §1, §5): bus, fleet registry, formation manager; imports sim_core, protocol."""

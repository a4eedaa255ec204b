"""The simulated rig: Kasa-protocol plugs, a lit world and a camera on it."""

"""Built-in rig files (TOML, shared/spec/rig-and-data.md); see plant.rig.load_rig."""

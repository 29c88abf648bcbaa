"""Scene presets (TOML data files). Kept as a package only so they ship with the wheel."""

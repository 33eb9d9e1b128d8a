"""Classification profiles shipped with groundlink: paper.toml, default.toml (see groundlink.profile)."""

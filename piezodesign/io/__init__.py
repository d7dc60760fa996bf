"""Input and output: measured data, strict JSON and atomic writes, the TOML schema, artefacts."""

"""Model files: a servo-constraint problem written as YAML or TOML text, read without running any of it."""

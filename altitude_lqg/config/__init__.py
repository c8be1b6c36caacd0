"""Node parameters: the declared tables resolved against the core's defaults, generated YAML, help and docs."""

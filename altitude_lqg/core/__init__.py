"""The package's plumbing, imported by every layer: errors, files, YAML, command lines, processes, the parameter
rules.
"""

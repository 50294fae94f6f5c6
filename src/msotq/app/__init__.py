"""Applications over the library, beside the CLI: the scenario sweep and the SLAM table."""

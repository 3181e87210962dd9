"""The controller service: the daemon, its configuration and the pure control core
(`control/`), as installed on a rig PC (docs/operation.md)."""

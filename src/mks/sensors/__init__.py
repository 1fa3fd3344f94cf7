"""The multisensor kernel: physical and logical sensors, the specification, fusion and tasks."""

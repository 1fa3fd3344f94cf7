"""The simulated world: scenes, primitives and procedural objects, ray casting, simulated sensors."""

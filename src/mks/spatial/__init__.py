"""Low-level representation: k-d indexes (static and dynamic), the spatial proximity graph, structure from it."""

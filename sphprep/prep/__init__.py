"""mesh -> scene: loading, welding, cleaning and orienting (``mesh``, the only trimesh user), facets, shared
edges, shared vertices and warnings (``features``), and the :class:`Scene` (``scene``)."""

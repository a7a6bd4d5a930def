"""Runtime nodes, one module per node family; each states its semantics on top."""

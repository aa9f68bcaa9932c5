"""Source demonstrations: scripted demonstrators, collection and the per-step recorder,
robomimic-format HDF5, and their stage segments and object-centric transform (`source`)."""

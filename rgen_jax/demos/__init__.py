"""Source demonstrations: scripted demonstrators, annotation, robomimic-format HDF5."""

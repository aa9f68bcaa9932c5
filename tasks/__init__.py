"""Task scenes (MJCF) and task definitions; `tasks.common` holds the arena and the Panda."""

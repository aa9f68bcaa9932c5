"""Threading: grasp the needle, thread it through the tripod's ring."""

from tasks.threading.task import Threading

__all__ = ["Threading"]

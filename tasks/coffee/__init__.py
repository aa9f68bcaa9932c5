"""Coffee: grasp the pod, insert it in the machine's holder, close the lid."""

from tasks.coffee.task import Coffee

__all__ = ["Coffee"]

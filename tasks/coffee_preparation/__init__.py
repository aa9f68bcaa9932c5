"""Coffee Preparation: mug under the machine and lid open, drawer open, pod from the drawer into
the holder, lid closed."""

from tasks.coffee_preparation.task import CoffeePreparation

__all__ = ["CoffeePreparation"]

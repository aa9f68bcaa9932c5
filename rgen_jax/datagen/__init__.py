"""Data generation: batched MimicGen replay and skill mode (planned connects), the dataset
run (`run.generate_dataset`) and its CLI; source segments and transforms are `demos.source`."""

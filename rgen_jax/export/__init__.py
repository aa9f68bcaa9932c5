"""Datasets out to other ecosystems: `lerobot` writes a demo file as a LeRobot dataset."""

"""Motion planning for the connect segments: batched IK (mink as the reference)."""

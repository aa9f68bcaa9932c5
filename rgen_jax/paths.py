"""Checks a command runs on its output paths before it computes or writes anything, so that a
refused command fails in a second with one clear line and leaves nothing behind."""

import os
import pathlib


def check_output(path: str | pathlib.Path, overwrite: bool = False, folder: bool = False):
    """`path` can be written as a file (a folder with `folder`): ValueError naming the path and
    the problem otherwise (it exists and `overwrite` is off, it is a folder where a file is
    meant or the other way round, an ancestor is a file, the nearest existing ancestor is not
    writable)."""
    path = pathlib.Path(path)
    if path.exists():
        if path.is_dir() != folder:
            raise ValueError(f"{path}: is {'not ' if folder else ''}a directory")
        if not overwrite and not folder:
            raise ValueError(f"{path}: exists (pass --overwrite to replace it)")
    parent = path.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"{path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"{path}: {parent} is not writable")
    return path

"""How every ablation writes its result: a markdown table and a CSV of its rows in the run."""

import csv
import pathlib


def write_table(run: pathlib.Path, name: str, lines: list[str], rows: list[dict], log) -> None:
    """RUN/<name>.md from the markdown `lines`, RUN/<name>.csv from `rows` (dicts with the
    same keys); the markdown is logged too."""
    (run / f"{name}.md").write_text("\n".join(lines) + "\n")
    with open(run / f"{name}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    log("\n".join(lines))

"""What each task scene asks of MJX's collision and solver stages, per substep.

  python bench/contact_counts.py [--task threading ...] [--out r.jsonl]

Prints one JSON line per task: explicit pairs, the robot's pairs, contact slots (MJX computes
every slot every substep; `max_contact_points` caps how many reach the solver), constraint rows
(nefc, the solver's problem size) and the pairs left on MuJoCo's pair defaults. CPU only, no
simulation: these are the compiled sizes.
"""

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import mujoco  # noqa: E402
from mujoco import mjx  # noqa: E402

import tasks  # noqa: E402
from rgen_jax.sim import scene  # noqa: E402

ROBOT_BODIES = ("link", "right_", "leftfinger", "rightfinger", "finger_joint")


def counts(name: str) -> dict:
    task = tasks.make(name, "D2")
    m = task.model
    robot = {
        i for i in range(m.ngeom) if m.body(int(m.geom_bodyid[i])).name.startswith(ROBOT_BODIES)
    }
    robot_pairs = sum(
        int(m.pair_geom1[i]) in robot or int(m.pair_geom2[i]) in robot for i in range(m.npair)
    )
    d = mjx.make_data(m, impl="jax")
    defaults = scene.PAIR_DEFAULTS
    on_defaults = sum(
        scene.pair_params(m, i) == defaults
        and scene.mix_pair(m, int(m.pair_geom1[i]), int(m.pair_geom2[i])) != defaults
        for i in range(m.npair)
    )
    return {
        "bench": "contacts",
        "task": name,
        "pairs": int(m.npair),
        "robot_pairs": int(robot_pairs),
        "contact_slots": int(d._impl.contact.dist.shape[0]),
        "constraint_rows": int(d._impl.efc_J.shape[0]),
        "pairs_on_mujoco_defaults": int(on_defaults),
        "solver_iterations": int(m.opt.iterations),
        "integrator": mujoco.mjtIntegrator(m.opt.integrator).name,
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", nargs="+", default=sorted(tasks.REGISTRY))
    p.add_argument("--out", help="append the JSON lines here")
    args = p.parse_args(argv)
    for name in args.task:
        row = counts(name)
        print(json.dumps(row), flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()

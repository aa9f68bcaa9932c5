"""Write tasks/coffee/scene.xml (the holder's staves, the pod's rim and their contact pairs).

python tasks/coffee/make_scene.py [--pad-pair 'solref="0.004 1" ...' --out OTHER.xml]
"""

import argparse
import math
import pathlib

N_STAVES = 16  # staves of the pod holder (robosuite: 64)
R_IN = 0.025  # holder inner radius (robosuite)
T = 0.00225  # stave half thickness (radial)
HALF_TAN = R_IN * math.tan(math.pi / N_STAVES) + 0.0006  # closes the gaps between staves
# Extra attributes of the pad-pod <pair>s; the contact parameters come from the geoms and the
# task's declared deviations (tasks/coffee/task.py, rgen_jax/sim/scene.py).
PAD_PAIR = ""
N_RIM = 8  # spheres of the pod rim
R_RIM, RIM_SPHERE, RIM_Z = 0.0218, 0.0025, 0.0214  # outer reach 0.0243 (robosuite's rim)


def holder_staves(indent: str = "        ") -> list[str]:
    """The pod holder's box staves (children of `coffee_machine_pod_holder_root`)."""
    staves = []
    for i in range(N_STAVES):
        a = 2 * math.pi * i / N_STAVES
        r = R_IN + T
        staves.append(
            f'{indent}<geom class="machine" name="coffee_machine_pod_holder_stave_{i}" type="box" '
            f'size="{T} {HALF_TAN:.5f} 0.028" pos="{r * math.cos(a):.5f} {r * math.sin(a):.5f} 0" '
            f'euler="0 0 {a:.5f}" material="holder"/>'
        )
    return staves


def pod_rim(indent: str = "      ") -> list[str]:
    """The pod's rim spheres (children of `coffee_pod`)."""
    rim = []
    for i in range(N_RIM):
        a = 2 * math.pi * (i + 0.5) / N_RIM
        rim.append(
            f'{indent}<geom class="pod" name="coffee_pod_rim_{i}" type="sphere" '
            f'size="{RIM_SPHERE}" '
            f'pos="{R_RIM * math.cos(a):.5f} {R_RIM * math.sin(a):.5f} {RIM_Z}"/>'
        )
    return rim


def pod_pairs(pad_pair: str = PAD_PAIR) -> list[str]:
    """Contact pairs of the pod with the holder, the lid and the gripper's pads."""
    pairs = []
    for i in range(N_RIM):
        for j in range(N_STAVES):
            stave = f"coffee_machine_pod_holder_stave_{j}"
            pairs.append(f'    <pair geom1="coffee_pod_rim_{i}" geom2="{stave}"/>')
        pairs.append(f'    <pair geom1="coffee_pod_rim_{i}" geom2="coffee_machine_lid_main"/>')
    for j in range(N_STAVES):
        pairs.append(
            f'    <pair geom1="coffee_pod_centre" geom2="coffee_machine_pod_holder_stave_{j}"/>'
        )
    for g in ["coffee_pod_body"] + [f"coffee_pod_rim_{i}" for i in range(0, N_RIM, 2)]:
        for f in ["finger1_pad_collision", "finger2_pad_collision"]:
            pairs.append(f'    <pair geom1="{g}" geom2="{f}"{" " + pad_pair if pad_pair else ""}/>')
    return pairs


def fill(template: str, pad_pair: str = PAD_PAIR, **more: list[str]) -> str:
    """`template` with the machine's and pod's generated parts (and `more`: NAME -> lines for
    @NAME@) filled in."""
    parts = {"STAVES": holder_staves(), "RIM": pod_rim(), "PAIRS": pod_pairs(pad_pair), **more}
    out = template.replace("@N_STAVES@", str(N_STAVES)).replace("@N_RIM@", str(N_RIM))
    for name, lines in parts.items():
        out = out.replace(f"@{name}@", "\n".join(lines))
    return out


def scene(pad_pair: str = PAD_PAIR) -> str:
    template = (pathlib.Path(__file__).parent / "scene.xml.in").read_text()
    return fill(template, pad_pair)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--pad-pair", default=PAD_PAIR, help="attributes of the pad-pod <pair>s")
    p.add_argument("--out", default=str(pathlib.Path(__file__).parent / "scene.xml"))
    args = p.parse_args()
    out = pathlib.Path(args.out)
    out.write_text(scene(args.pad_pair))
    print(out)

"""Write tasks/coffee_preparation/scene.xml: this task's template (scene.xml.in) with the Coffee
scene's machine (without its cup) and pod, the mug's staves and every contact pair.

python tasks/coffee_preparation/make_scene.py [--out OTHER.xml]
"""

import argparse
import math
import pathlib
import re

from tasks.coffee import make_scene as coffee

N_MUG = 8  # staves of the mug's body
MUG_R_OUT, MUG_WALL = 0.035, 0.005
MUG_CENTRE_Y = -0.0225
MUG_Z = (-0.0386, 0.0418)  # bottom and top of the mug (mug frame)
MUG_FLOOR_TOP = -0.031
PADS = ("finger1_pad_collision", "finger2_pad_collision")


def _block(text: str, name: str) -> str:
    """The lines between `<!-- name -->` and `<!-- /name -->` of the Coffee template."""
    m = re.search(rf"^[ \t]*<!-- {name} -->\n(.*?)^[ \t]*<!-- /{name} -->\n", text, re.M | re.S)
    if m is None:
        raise ValueError(f"tasks/coffee/scene.xml.in has no '{name}' block")
    return m.group(1).rstrip("\n")


def mug_geoms() -> tuple[list[str], list[str]]:
    """(geom lines, names of the body's geoms) of the mug; the handle is named mug_handle_*."""
    half_z = (MUG_Z[1] - MUG_Z[0]) / 2
    z = (MUG_Z[1] + MUG_Z[0]) / 2
    r = MUG_R_OUT - MUG_WALL / 2
    half_tan = MUG_R_OUT * math.tan(math.pi / N_MUG)
    lines, names = [], []
    for i in range(N_MUG):
        a = 2 * math.pi * i / N_MUG
        name = f"mug_stave_{i}"
        lines.append(
            f'      <geom class="mug" name="{name}" '
            f'size="{MUG_WALL / 2} {half_tan:.5f} {half_z:.4f}" '
            f'pos="{r * math.cos(a):.5f} {MUG_CENTRE_Y + r * math.sin(a):.5f} {z:.4f}" '
            f'euler="0 0 {a:.5f}"/>'
        )
        names.append(name)
    inner = (MUG_R_OUT - MUG_WALL) / math.sqrt(2)
    floor_half = (MUG_FLOOR_TOP - MUG_Z[0]) / 2
    lines.append(
        f'      <geom class="mug" name="mug_floor" size="{inner:.4f} {inner:.4f} {floor_half:.4f}" '
        f'pos="0 {MUG_CENTRE_Y} {MUG_Z[0] + floor_half:.4f}"/>'
    )
    names.append("mug_floor")
    # Handle: two arms from the wall (y 0.0125) out to the bar, and the bar (y 0.037-0.044).
    for name, size, pos in (
        ("mug_handle_top", "0.0065 0.016 0.003", "0 0.028 0.023"),
        ("mug_handle_bottom", "0.0065 0.016 0.003", "0 0.028 -0.017"),
        ("mug_handle_bar", "0.0065 0.0035 0.023", "0 0.0405 0.003"),
    ):
        lines.append(f'      <geom class="mug" name="{name}" size="{size}" pos="{pos}"/>')
    return lines, names


def mug_pairs(body: list[str]) -> list[str]:
    handle = ["mug_handle_top", "mug_handle_bottom", "mug_handle_bar"]
    pairs = []
    for g in body:  # resting on the table or on the machine's drip plate, against its tower
        for other in ("table_collision", "coffee_machine_base_g0", "coffee_machine_body"):
            pairs.append(f'    <pair geom1="{g}" geom2="{other}"/>')
    for g in body[:-1] + handle:  # the gripper (the floor is out of its reach)
        pairs += [f'    <pair geom1="{g}" geom2="{p}"/>' for p in PADS]
        pairs.append(f'    <pair geom1="{g}" geom2="hand_collision"/>')
    for g in handle:  # MimicGen's tolerant grasp: a pad and the other finger on the handle
        for f in ("finger1_collision", "finger2_collision"):
            pairs.append(f'    <pair geom1="{g}" geom2="{f}"/>')
    return pairs


def drawer_pairs() -> list[str]:
    pairs = []
    # The pod rides in the drawer: on its bottom, between its panels and rails.
    for g in ("coffee_pod_body", "coffee_pod_centre"):
        for d in ("drawer_bottom", "drawer_tray_1", "drawer_tray_2", "drawer_tray_3",
                  "drawer_tray_4"):  # fmt: skip
            pairs.append(f'    <pair geom1="{g}" geom2="{d}"/>')
    # The gripper pulls the handle and meets the cabinet.
    for h in ("drawer_handle_l", "drawer_handle_r", "drawer_handle_bar"):
        for f in PADS + ("finger1_collision", "finger2_collision", "hand_collision"):
            pairs.append(f'    <pair geom1="{h}" geom2="{f}"/>')
    for c in ("drawer_top_surface", "drawer_tray_1", "drawer_tray_2"):
        for f in PADS + ("hand_collision",):
            pairs.append(f'    <pair geom1="{c}" geom2="{f}"/>')
    return pairs


ARM = (
    "hand_collision",
    "finger1_collision",
    "finger2_collision",
    "finger1_pad_collision",
    "finger2_pad_collision",
    "link7_collision",
)
TOWER = (
    "coffee_machine_body",
    "coffee_machine_ridge",
    "coffee_machine_bracket",
    "coffee_machine_base_g0",
)


def _machine_pairs(block: str) -> str:
    """Coffee's machine pairs without the arm's pairs with the tower, ridge, bracket and drip
    plate: the scripted mug placement and lid opening work beside the tower, and with those
    pairs the demonstrator never placed the mug (README, deviations from robosuite)."""

    def keep(line: str) -> bool:
        return not (any(f'"{a}"' in line for a in ARM) and any(f'"{t}"' in line for t in TOWER))

    return "\n".join(line for line in block.splitlines() if keep(line))


def scene() -> str:
    src = (pathlib.Path(coffee.__file__).parent / "scene.xml.in").read_text()
    machine = "\n".join(
        line for line in _block(src, "machine").splitlines() if "coffee_machine_cup" not in line
    )
    # The decorative cup's geom spans two lines in the Coffee template.
    machine = re.sub(r'\n\s*contype="0" conaffinity="0" mass="0.001" material="cup"/>', "", machine)
    geoms, body = mug_geoms()
    template = (pathlib.Path(__file__).parent / "scene.xml.in").read_text()
    template = (
        template.replace("@COFFEE_DEFAULTS@", _block(src, "defaults"))
        .replace("@COFFEE_ASSETS@", _block(src, "assets"))
        .replace("@MACHINE@", machine)
        .replace("@POD@", _block(src, "pod"))
        .replace("@MACHINE_PAIRS@", _machine_pairs(_block(src, "machine pairs")))
        .replace("@N_MUG@", str(N_MUG))
    )
    return coffee.fill(template, MUG=geoms, MUG_PAIRS=mug_pairs(body), DRAWER_PAIRS=drawer_pairs())


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--out", default=str(pathlib.Path(__file__).parent / "scene.xml"))
    args = p.parse_args()
    out = pathlib.Path(args.out)
    out.write_text(scene())
    print(out)

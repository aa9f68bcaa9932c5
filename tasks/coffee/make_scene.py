"""Write tasks/coffee/scene.xml (the holder's staves, the pod's rim and their contact pairs).

python tasks/coffee/make_scene.py
"""

import math
import pathlib

N_STAVES = 16  # staves of the pod holder (robosuite: 64)
R_IN = 0.025  # holder inner radius (robosuite)
T = 0.00225  # stave half thickness (radial)
HALF_TAN = R_IN * math.tan(math.pi / N_STAVES) + 0.0006  # closes the gaps between staves
N_RIM = 8  # spheres of the pod rim
R_RIM, RIM_SPHERE, RIM_Z = 0.0218, 0.0025, 0.0214  # outer reach 0.0243 (robosuite's rim)


def scene() -> str:
    staves = []
    for i in range(N_STAVES):
        a = 2 * math.pi * i / N_STAVES
        r = R_IN + T
        staves.append(
            f'        <geom class="machine" name="coffee_machine_pod_holder_stave_{i}" type="box" '
            f'size="{T} {HALF_TAN:.5f} 0.028" pos="{r * math.cos(a):.5f} {r * math.sin(a):.5f} 0" '
            f'euler="0 0 {a:.5f}" material="holder"/>'
        )
    rim = []
    for i in range(N_RIM):
        a = 2 * math.pi * (i + 0.5) / N_RIM
        rim.append(
            f'      <geom class="pod" name="coffee_pod_rim_{i}" type="sphere" size="{RIM_SPHERE}" '
            f'pos="{R_RIM * math.cos(a):.5f} {R_RIM * math.sin(a):.5f} {RIM_Z}"/>'
        )
    pairs = []
    for i in range(N_RIM):
        for j in range(N_STAVES):
            stave = f"coffee_machine_pod_holder_stave_{j}"
            pairs.append(f'    <pair geom1="coffee_pod_rim_{i}" geom2="{stave}"/>')
        pairs.append(f'    <pair geom1="coffee_pod_rim_{i}" geom2="coffee_machine_lid_main"/>')
    for g in ["coffee_pod_body"] + [f"coffee_pod_rim_{i}" for i in range(0, N_RIM, 2)]:
        for f in ["finger1_pad_collision", "finger2_pad_collision"]:
            pairs.append(f'    <pair geom1="{g}" geom2="{f}"/>')
    template = (pathlib.Path(__file__).parent / "scene.xml.in").read_text()
    return (
        template.replace("@N_STAVES@", str(N_STAVES))
        .replace("@N_RIM@", str(N_RIM))
        .replace("@STAVES@", "\n".join(staves))
        .replace("@RIM@", "\n".join(rim))
        .replace("@PAIRS@", "\n".join(pairs))
    )


if __name__ == "__main__":
    out = pathlib.Path(__file__).parent / "scene.xml"
    out.write_text(scene())
    print(out)

"""Scene loading: compile an MJCF and give its explicit contact pairs the geoms' parameters.

MuJoCo compiles a `<pair>` that sets no attributes to the pair defaults (friction 1, condim 3,
solref 0.02, margin 0), not to what its two geoms say; robosuite's scenes collide by
contype/conaffinity, where the geoms' values are mixed. The scenes here list explicit pairs (MJX
pays for every candidate pair), so `load_scene` writes every pair's parameters from its geoms by
MuJoCo's own rule (`mix_pair`, the same as `mj_contactParam`), then applies the task's declared
deviations (`ContactDeviation`), each with its reason. A geom edit thus reaches its contacts.
"""

import dataclasses
import fnmatch
import pathlib
from collections.abc import Sequence

import mujoco
import numpy as np

_MINVAL = 1e-15  # mjMINVAL


@dataclasses.dataclass(frozen=True)
class PairParams:
    """Contact parameters of one geom pair (the fields of a compiled `<pair>`)."""

    condim: int
    friction: tuple[float, float, float, float, float]  # slide, slide, spin, roll, roll
    solref: tuple[float, float]
    solimp: tuple[float, float, float, float, float]
    margin: float
    gap: float


# What MuJoCo compiles a `<pair>` without attributes to.
PAIR_DEFAULTS = PairParams(
    3, (1.0, 1.0, 0.005, 0.0001, 0.0001), (0.02, 1.0), (0.9, 0.95, 0.001, 0.5, 2.0), 0.0, 0.0
)


@dataclasses.dataclass(frozen=True)
class ContactDeviation:
    """Parameters a task sets on purpose for the pairs whose geoms match `geom1` and `geom2`
    (fnmatch patterns, either order), instead of the mixing rule's. Unset fields keep the mixed
    value. `reason` says why and what it was measured to change."""

    geom1: str
    geom2: str
    reason: str
    condim: int | None = None
    friction: tuple[float, ...] | None = None
    solref: tuple[float, float] | None = None
    solimp: tuple[float, ...] | None = None
    margin: float | None = None

    def matches(self, name1: str, name2: str) -> bool:
        def both(a, b):
            return fnmatch.fnmatchcase(a, self.geom1) and fnmatch.fnmatchcase(b, self.geom2)

        return both(name1, name2) or both(name2, name1)

    def apply(self, p: PairParams) -> PairParams:
        changes = {}
        for field in ("condim", "friction", "solref", "solimp", "margin"):
            value = getattr(self, field)
            if value is not None:
                changes[field] = tuple(value) if isinstance(value, Sequence) else value
        if "solimp" in changes and len(changes["solimp"]) == 3:
            changes["solimp"] = changes["solimp"] + p.solimp[3:]
        return dataclasses.replace(p, **changes)


# The stiff pad contact of a held object swinging on a handle (Nut Assembly's nuts, Coffee
# Preparation's mug): torsional friction 0.01 at condim 4, solref 0.004, solimp 0.99 0.999.
HELD_BY_HANDLE = {
    "condim": 4,
    "friction": (2.0, 2.0, 0.01, 0.0001, 0.0001),
    "solref": (0.004, 1.0),
    "solimp": (0.99, 0.999, 0.001),
}


def at_pair_defaults(geom1: str, geom2: str, reason: str, **more) -> ContactDeviation:
    """A deviation that keeps MuJoCo's pair defaults (condim 3, friction 1, solref 0.02,
    solimp 0.9 0.95) for the matching pairs; `more` sets further fields (e.g. margin)."""
    d = PAIR_DEFAULTS
    return ContactDeviation(geom1, geom2, reason, condim=d.condim, friction=d.friction,
                            solref=d.solref, solimp=d.solimp[:3], **more)  # fmt: skip


def mix_pair(m: mujoco.MjModel, g1: int, g2: int) -> PairParams:
    """The contact parameters MuJoCo gives geoms `g1` and `g2` when they collide by
    contype/conaffinity (engine_collision_driver.c, `mj_contactParam`): the higher-priority
    geom's values; at equal priority the larger condim, the larger friction per component,
    solref and solimp averaged with solmix weights (direct solrefs: the smaller), the margins
    and gaps added."""
    # MuJoCo 3.17 adds the two geoms' margins (checked against mj_forward's contacts), and the
    # gaps likewise.
    margin = float(m.geom_margin[g1] + m.geom_margin[g2])
    gap = float(m.geom_gap[g1] + m.geom_gap[g2])
    p1, p2 = int(m.geom_priority[g1]), int(m.geom_priority[g2])
    if p1 != p2:
        g = g1 if p1 > p2 else g2
        f = m.geom_friction[g]
        return PairParams(
            condim=int(m.geom_condim[g]),
            friction=tuple(float(x) for x in (f[0], f[0], f[1], f[2], f[2])),
            solref=tuple(float(x) for x in m.geom_solref[g]),
            solimp=tuple(float(x) for x in m.geom_solimp[g]),
            margin=margin,
            gap=gap,
        )
    s1, s2 = float(m.geom_solmix[g1]), float(m.geom_solmix[g2])
    if s1 >= _MINVAL and s2 >= _MINVAL:
        mix = s1 / (s1 + s2)
    elif s1 < _MINVAL and s2 < _MINVAL:
        mix = 0.5
    else:
        mix = 0.0 if s1 < _MINVAL else 1.0
    r1, r2 = m.geom_solref[g1], m.geom_solref[g2]
    if r1[0] > 0 and r2[0] > 0:
        solref = mix * r1 + (1 - mix) * r2
    else:
        solref = np.minimum(r1, r2)
    solimp = mix * m.geom_solimp[g1] + (1 - mix) * m.geom_solimp[g2]
    f = np.maximum(m.geom_friction[g1], m.geom_friction[g2])
    return PairParams(
        condim=int(max(m.geom_condim[g1], m.geom_condim[g2])),
        friction=tuple(float(x) for x in (f[0], f[0], f[1], f[2], f[2])),
        solref=tuple(float(x) for x in solref),
        solimp=tuple(float(x) for x in solimp),
        margin=margin,
        gap=gap,
    )


def pair_params(m: mujoco.MjModel, i: int) -> PairParams:
    """The compiled parameters of pair `i`."""
    return PairParams(
        condim=int(m.pair_dim[i]),
        friction=tuple(float(x) for x in m.pair_friction[i]),
        solref=tuple(float(x) for x in m.pair_solref[i]),
        solimp=tuple(float(x) for x in m.pair_solimp[i]),
        margin=float(m.pair_margin[i]),
        gap=float(m.pair_gap[i]),
    )


def pair_names(m: mujoco.MjModel, i: int) -> tuple[str, str]:
    return m.geom(int(m.pair_geom1[i])).name, m.geom(int(m.pair_geom2[i])).name


def deviation_of(
    m: mujoco.MjModel, i: int, deviations: Sequence[ContactDeviation]
) -> ContactDeviation | None:
    """The first deviation that matches pair `i`, or None."""
    names = pair_names(m, i)
    return next((dev for dev in deviations if dev.matches(*names)), None)


def expected_pair(
    m: mujoco.MjModel, i: int, deviations: Sequence[ContactDeviation] = ()
) -> PairParams:
    """What pair `i` should compile to: the mixing rule, then the matching deviation."""
    p = mix_pair(m, int(m.pair_geom1[i]), int(m.pair_geom2[i]))
    dev = deviation_of(m, i, deviations)
    return p if dev is None else dev.apply(p)


def mix_pairs(m: mujoco.MjModel, deviations: Sequence[ContactDeviation] = ()) -> None:
    """Write every explicit pair's parameters from its geoms (`expected_pair`), in place.

    Raises:
      ValueError: a deviation that matches no pair (a renamed geom would silently drop it).
    """
    used = set()
    for i in range(m.npair):
        dev = deviation_of(m, i, deviations)
        if dev is not None:
            used.add(id(dev))
        p = expected_pair(m, i, deviations)
        m.pair_dim[i] = p.condim
        m.pair_friction[i] = p.friction
        m.pair_solref[i] = p.solref
        m.pair_solreffriction[i] = 0.0  # as geom contacts: the friction rows use solref
        m.pair_solimp[i] = p.solimp
        m.pair_margin[i] = p.margin
        m.pair_gap[i] = p.gap
    unused = [d for d in deviations if id(d) not in used]
    if unused:
        raise ValueError(
            "contact deviations match no pair: "
            + ", ".join(f"({d.geom1}, {d.geom2})" for d in unused)
        )


def swap_camera_poses(m: mujoco.MjModel, cam1: str, cam2: str) -> None:
    """Exchange the poses (and fields of view) of two cameras of the same body, in place."""
    a, b = m.camera(cam1).id, m.camera(cam2).id
    if m.cam_bodyid[a] != m.cam_bodyid[b]:
        raise ValueError(f"cameras {cam1} and {cam2} hang on different bodies")
    for field in ("cam_pos", "cam_quat", "cam_pos0", "cam_mat0", "cam_fovy"):
        arr = getattr(m, field)
        arr[a], arr[b] = arr[b].copy(), arr[a].copy()


def load_scene(
    path: str | pathlib.Path, deviations: Sequence[ContactDeviation] = ()
) -> mujoco.MjModel:
    """Compile the MJCF at `path` and mix its pairs' contact parameters (`mix_pairs`).

    Raises:
      FileNotFoundError: no file at `path`.
      ValueError: the MJCF does not compile, or a deviation matches no pair.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no scene file at {path}")
    try:
        m = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:
        raise ValueError(f"could not compile scene {path}: {err}") from err
    mix_pairs(m, deviations)
    return m

"""A robomimic-format demo file as a LeRobot dataset (codebase version v2.1).

Layout (what `lerobot.datasets.LeRobotDataset` reads; v3.0's converter takes it as it is):
  meta/info.json            features (dtype, shape, names; video encoding), fps, totals, paths
  meta/tasks.jsonl          {"task_index", "task"}: the task's instruction
  meta/episodes.jsonl       {"episode_index", "tasks", "length"} per episode
  meta/episodes_stats.jsonl per episode and feature: min, max, mean, std, count
  data/chunk-000/episode_000000.parquet                 one row per control step
  videos/chunk-000/observation.images.<camera>/episode_000000.mp4
  (episode k in chunk k // 1000, as LeRobot numbers them)

Per step: `action` (7) the OSC_POSE action; `observation.state` (9) eef position, eef quaternion
(x-y-z-w) and the finger joints, robomimic's proprioception; `observation.environment_state`
the `object` observation; `observation.sim_state` the flattened qpos and qvel (what rgen-jax
replays exactly); `next.reward` / `next.success` task success after the step's action and
`next.done` on an episode's last step; the index columns. Camera frames come from the file's
`<camera>_image` observations, or are rendered from its states when it has none (generated
files store none). Videos are H.264 (PyAV) at `VideoConfig`'s quality with a key frame every
`gop` frames, as LeRobot encodes for random access.
"""

import dataclasses
import json
import pathlib
import shutil
import time

import av
import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rgen_jax.demos import hdf5

CODEBASE_VERSION = "v2.1"
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
PROPRIO = (
    ("robot0_eef_pos", ("eef_x", "eef_y", "eef_z")),
    ("robot0_eef_quat", ("eef_qx", "eef_qy", "eef_qz", "eef_qw")),
    ("robot0_gripper_qpos", ("finger_left", "finger_right")),
)
ACTION_NAMES = ("dx", "dy", "dz", "dax", "day", "daz", "gripper")


@dataclasses.dataclass(frozen=True)
class VideoConfig:
    """MP4 encoding of the camera streams.

    Attributes:
      codec: an FFmpeg encoder PyAV ships ("libx264", or "libsvtav1" as LeRobot's default).
      pix_fmt: pixel format; yuv420p plays everywhere.
      crf: constant rate factor (lower is closer to the frames; 18 is near lossless for H.264).
      gop: frames between key frames (LeRobot uses 2: decoding a random frame stays cheap).
    """

    codec: str = "libx264"
    pix_fmt: str = "yuv420p"
    crf: int = 18
    gop: int = 2


def video_key(camera: str) -> str:
    return f"observation.images.{camera}"


def encode_video(path: pathlib.Path, frames: np.ndarray, fps: int, cfg: VideoConfig) -> None:
    """Write (T, H, W, 3) uint8 frames as an MP4 of `fps` frames per second."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(cfg.codec, rate=fps)
        stream.height, stream.width = frames.shape[1:3]
        stream.pix_fmt = cfg.pix_fmt
        stream.options = {"crf": str(cfg.crf), "g": str(cfg.gop)}
        for frame in frames:
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())


def decode_video(path: str | pathlib.Path) -> np.ndarray:
    """Every frame of an MP4 as (T, H, W, 3) uint8."""
    with av.open(str(path)) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    return np.stack(frames)


def _stats(x: np.ndarray) -> dict:
    x = np.asarray(x, np.float64)
    return {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
            "std": x.std(0).tolist(), "count": [len(x)]}  # fmt: skip


def _image_stats(frames: np.ndarray) -> dict:
    """Per-channel statistics of frames scaled to [0, 1], shaped (3, 1, 1) as LeRobot's."""
    x = frames.reshape(-1, 3).astype(np.float64) / 255.0

    def c(v):
        return [[[float(a)]] for a in v]

    return {"min": c(x.min(0)), "max": c(x.max(0)), "mean": c(x.mean(0)), "std": c(x.std(0)),
            "count": [len(frames)]}  # fmt: skip


def _columns(demo: dict, success_signal: str) -> dict[str, np.ndarray]:
    """The numeric per-step columns of one demo."""
    obs = demo["obs"]
    n = len(demo["actions"])
    # A row's success is the task's after its action: the next state's signal. The files this
    # project writes hold successful episodes cut at their first success, so the last action's.
    signal = np.asarray(demo["datagen_info"]["subtask_term_signals"][success_signal], bool)
    success = np.append(signal[1:], True)
    done = np.zeros(n, bool)
    done[-1] = True
    cols = {
        "action": np.asarray(demo["actions"], np.float32),
        "observation.state": np.concatenate(
            [np.asarray(obs[k], np.float32) for k, _ in PROPRIO], axis=1
        ),
        "observation.sim_state": np.asarray(demo["states"], np.float32),
        "next.reward": success.astype(np.float32),
        "next.success": success,
        "next.done": done,
    }
    if "object" in obs:
        cols["observation.environment_state"] = np.asarray(obs["object"], np.float32)
    return cols


def _index_columns(n: int, fps: int, episode: int, start: int) -> dict[str, np.ndarray]:
    """LeRobot's per-row bookkeeping: time, frame, episode, global index, task."""
    frame = np.arange(n, dtype=np.int64)
    return {"timestamp": (frame / fps).astype(np.float32), "frame_index": frame,
            "episode_index": np.full(n, episode, np.int64), "index": start + frame,
            "task_index": np.zeros(n, np.int64)}  # fmt: skip


def _table(cols: dict) -> pa.Table:
    """One episode's parquet table: (T, d) columns as fixed-size lists, (T,) as scalars."""
    arrays = {}
    for key, x in cols.items():
        if x.ndim == 2:
            flat = pa.array(x.reshape(-1), type=pa.float32())
            arrays[key] = pa.FixedSizeListArray.from_arrays(flat, x.shape[1])
        else:
            arrays[key] = pa.array(x)
    return pa.table(arrays)


def _features(cols: dict, obs_names: dict, cameras: dict, fps: int, cfg: VideoConfig) -> dict:
    """info.json's features: the numeric columns, the index columns and the videos."""
    feats = {}
    for key, x in cols.items():
        dtype = "bool" if x.dtype == bool else "float32"
        shape = [int(x.shape[1])] if x.ndim == 2 else [1]
        feats[key] = {"dtype": dtype, "shape": shape, "names": obs_names.get(key)}
    for cam, (h, w) in cameras.items():
        feats[video_key(cam)] = {
            "dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"],
            "info": {"video.height": h, "video.width": w, "video.codec": _codec_name(cfg.codec),
                     "video.pix_fmt": cfg.pix_fmt, "video.is_depth_map": False,
                     "video.fps": fps, "video.channels": 3, "has_audio": False},
        }  # fmt: skip
    index = ("frame_index", "episode_index", "index", "task_index")
    for key, dtype in (("timestamp", "float32"), *((k, "int64") for k in index)):
        feats[key] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def _codec_name(encoder: str) -> str:
    return {"libx264": "h264", "libsvtav1": "av1", "libx265": "hevc"}.get(encoder, encoder)


def _write_jsonl(path: pathlib.Path, rows: list[dict]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))


def export_lerobot(
    dataset: str | pathlib.Path,
    out: str | pathlib.Path,
    *,
    fps: int = 20,
    cameras: tuple[str, ...] | None = None,
    video: VideoConfig = VideoConfig(),
    overwrite: bool = False,
    render_chunk: int = 256,
    max_episodes: int | None = None,
    log=print,
) -> dict:
    """Write `dataset` (a robomimic-format HDF5 of one of the tasks) as a LeRobot dataset at `out`.

    Args:
      cameras: the camera streams to write; None: the file's own image observations, or the
        task's cameras (rendered from the states) when it has none; () writes no video.
      fps: the dataset's frame rate (20: robosuite's control frequency).
      overwrite: replace an existing `out`; otherwise an existing `out` is an error.
      max_episodes: export only the file's first demos (None: all).
    Returns a summary: episodes, frames, cameras, rendered cameras, wall time, bytes written.

    The dataset is written under `<out>.tmp` and renamed when complete, so a killed export leaves
    no half-written dataset at `out`.
    """
    import tasks as task_registry  # noqa: PLC0415 (by name: the task registry)
    from rgen_jax.sim import EnvConfig  # noqa: PLC0415
    from rgen_jax.sim import render as render_lib  # noqa: PLC0415

    t0 = time.perf_counter()
    dataset, out = pathlib.Path(dataset), pathlib.Path(out)
    env_args = hdf5.validate(dataset)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} exists; pass overwrite=True (--overwrite) to replace it")
    if out.resolve() == dataset.resolve() or dataset.resolve().is_relative_to(out.resolve()):
        raise ValueError(f"--out {out} would replace the dataset {dataset}")
    if fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    try:
        av.codec.Codec(video.codec, "w")
    except Exception as err:  # PyAV raises its own UnknownCodecError
        raise ValueError(f"video encoder {video.codec!r} is not in this PyAV build: {err}") from err
    if max_episodes is not None and max_episodes < 1:
        raise ValueError(f"max_episodes must be >= 1, got {max_episodes}")
    task = task_registry.make(env_args["task"], env_args["variant"])
    stored = tuple(env_args.get("cameras") or ())
    cameras = (stored or task.cameras) if cameras is None else tuple(cameras)
    image_size = tuple(env_args.get("image_size") or (84, 84))
    to_render = tuple(c for c in cameras if c not in stored)
    renderer = None
    if to_render:
        size = render_lib.RenderConfig(height=image_size[0], width=image_size[1])
        cfg = EnvConfig(horizon=task.horizon, cameras=to_render, render=size)
        env = task_registry.make(env_args["task"], env_args["variant"], env_config=cfg).make_env()
        renderer = render_lib.StateRenderer(env, chunk=render_chunk)
    success_signal = task.stages()[-1].name
    _check_keys(dataset, success_signal, [c for c in cameras if c in stored])
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        num, frames = _write(tmp, dataset, env_args, task, cameras, to_render, renderer, fps,
                             video, success_signal, max_episodes, log, t0)  # fmt: skip
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return {"out": str(out), "episodes": num, "frames": frames, "cameras": list(cameras),
            "rendered": list(to_render), "bytes": size,
            "wall_s": round(time.perf_counter() - t0, 1)}  # fmt: skip


def _check_keys(dataset: pathlib.Path, success_signal: str, stored_cameras) -> None:
    """Every key the export reads, in every demo, before anything is written."""
    need = [f"obs/{k}" for k, _ in PROPRIO] + [f"obs/{c}_image" for c in stored_cameras]
    need.append(f"datagen_info/subtask_term_signals/{success_signal}")
    with h5py.File(dataset, "r") as f:
        for name in hdf5.demo_names(f["data"]):
            for key in need:
                if key not in f["data"][name]:
                    raise hdf5.DatasetError(f"{dataset}:data/{name}: missing '{key}'")


def _write(tmp, dataset, env_args, task, cameras, to_render, renderer, fps, video,
           success_signal, max_episodes, log, t0) -> tuple[int, int]:  # fmt: skip
    """The dataset's files under `tmp`; returns (episodes, frames)."""
    (tmp / "meta").mkdir(parents=True)
    obs_names = {"action": list(ACTION_NAMES),
                 "observation.state": [n for _, names in PROPRIO for n in names]}  # fmt: skip
    episodes, ep_stats, start, features, sizes = [], [], 0, None, {}
    for k, (name, demo) in enumerate(hdf5.iter_demos(dataset)):
        if max_episodes is not None and k >= max_episodes:
            break
        cols = _columns(demo, success_signal)
        n = len(cols["action"])
        chunk = k // CHUNKS_SIZE
        path = tmp / DATA_PATH.format(episode_chunk=chunk, episode_index=k)
        path.parent.mkdir(parents=True, exist_ok=True)
        rows = {**cols, **_index_columns(n, fps, k, start)}
        pq.write_table(_table(rows), path)
        frames = {c: demo["obs"][f"{c}_image"] for c in cameras if c not in to_render}
        if renderer is not None:
            frames.update(renderer(demo["states"]))
        stats = {key: _stats(x if x.ndim == 2 else x[:, None]) for key, x in rows.items()}
        for cam in cameras:
            rel = VIDEO_PATH.format(episode_chunk=chunk, video_key=video_key(cam), episode_index=k)
            encode_video(tmp / rel, frames[cam], fps, video)
            stats[video_key(cam)] = _image_stats(frames[cam])
            sizes[cam] = tuple(int(s) for s in frames[cam].shape[1:3])
        features = features or _features(cols, obs_names, sizes, fps, video)
        episodes.append({"episode_index": k, "tasks": [task.instruction], "length": n,
                         "source_demo": name})  # fmt: skip
        ep_stats.append({"episode_index": k, "stats": stats})
        start += n
        if log is not None and (k + 1) % 100 == 0:
            log(f"[export] {k + 1} episodes, {start} frames ({time.perf_counter() - t0:.0f} s)")
    num = len(episodes)
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": "panda",
        "total_episodes": num,
        "total_frames": start,
        "total_tasks": 1,
        "total_videos": num * len(cameras),
        "total_chunks": (num - 1) // CHUNKS_SIZE + 1,
        "chunks_size": CHUNKS_SIZE,
        "fps": fps,
        "splits": {"train": f"0:{num}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if cameras else None,
        "features": features,
        "rgen_jax": {
            "source": str(dataset),
            "task": env_args["task"],
            "variant": env_args["variant"],
            "rendered_cameras": list(to_render),
        },
    }
    (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    _write_jsonl(tmp / "meta" / "tasks.jsonl", [{"task_index": 0, "task": task.instruction}])
    _write_jsonl(tmp / "meta" / "episodes.jsonl", episodes)
    _write_jsonl(tmp / "meta" / "episodes_stats.jsonl", ep_stats)
    return num, start


def read_episode(root: str | pathlib.Path, index: int) -> dict:
    """One episode of a LeRobot v2.1 dataset: its table's columns as numpy arrays and, per
    camera, the decoded frames ("videos": {video key: (T, H, W, 3)})."""
    root = pathlib.Path(root)
    info = json.loads((root / "meta" / "info.json").read_text())
    chunk = index // info["chunks_size"]
    table = pq.read_table(root / info["data_path"].format(episode_chunk=chunk, episode_index=index))
    cols = {}
    for name in table.column_names:
        col = table.column(name).combine_chunks()
        if pa.types.is_fixed_size_list(col.type):
            cols[name] = col.flatten().to_numpy().reshape(len(col), col.type.list_size)
        else:
            cols[name] = col.to_numpy(zero_copy_only=False)
    videos = {
        key: decode_video(root / info["video_path"].format(
            episode_chunk=chunk, video_key=key, episode_index=index))
        for key, feat in info["features"].items() if feat["dtype"] == "video"
    }  # fmt: skip
    return {"columns": cols, "videos": videos}

"""One verdict on a store: every fault training would refuse, found in one pass, and what resume does.

:func:`audit` checks each complete episode of an :class:`~kstar.data.store.EpisodeStore` against the
store's own metadata and against the other episodes: damaged arrays (digests, chunk files, lengths),
another task or robot than the store's, missing cameras or another image size, another number of
joints than the rest, a seed already stored (a duplicate) and arrays identical to an earlier episode
(a copy under another seed). Each :class:`Fault` is one line that names the episode and what is wrong.
``kstar dataset info --verify`` prints them; ``kstar collect --resume`` recollects damaged episodes
(their seeds are known) and moves every other faulty episode aside with :func:`quarantine` into
``STORE/quarantine/NAME`` with a note of why, never deleting it.

:func:`rebuild_metadata` restores a store whose top-level metadata was lost (every episode intact)
from the episodes' own attributes, when they agree with each other and with the settings given, and
refuses in one line otherwise.
"""

from __future__ import annotations

import datetime as _dt
import json
import shutil
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

from kstar.data.store import META_KEY, EpisodeStore, _zarr, new_meta
from kstar.exceptions import DatasetError

QUARANTINE = "quarantine"
#: faults that :func:`quarantine` repairs (the episode is moved aside); ``damaged`` is recollected instead
QUARANTINED_KINDS = ("foreign_task", "foreign_robot", "image_size", "joints", "duplicate_seed", "identical")


@dataclass(frozen=True)
class Fault:
    """One thing wrong with one episode of a store."""

    episode: str
    kind: str  # "damaged" or one of QUARANTINED_KINDS
    message: str  # one line, naming the store and the episode
    seed: int | None = None

    def to_dict(self) -> dict:
        return asdict(self)


def audit(store: EpisodeStore, full: bool = True) -> list[Fault]:
    """Every fault of ``store``'s complete episodes, in episode order (``full``: compare every digest)."""
    meta, faults = store.meta, []
    kept: list[tuple[str, dict]] = []
    for name in store.episode_names():
        where = f"{store.path}: episode {name}"
        try:
            store.verify(name, full=full)
            attrs = store.episode_attrs(name)
        except DatasetError as exc:
            faults.append(Fault(name, "damaged", str(exc), _seed_of(store, name)))
            continue
        seed = int(attrs["seed"])
        if attrs.get("task") != meta.get("task"):
            faults.append(Fault(name, "foreign_task", f"{where} holds task {attrs.get('task')!r}, the store "
                                f"{meta.get('task')!r}", seed))  # fmt: skip
            continue
        if attrs.get("robot") != meta.get("robot"):
            faults.append(Fault(name, "foreign_robot", f"{where} holds robot {attrs.get('robot')!r}, the store "
                                f"{meta.get('robot')!r}", seed))  # fmt: skip
            continue
        group = store._episodes_group()[name]
        size = _image_size(group, meta.get("cameras", []))
        if size is not None and size != meta.get("image_size"):
            faults.append(Fault(name, "image_size", f"{where} holds {size} px images, the store "
                                f"{meta.get('image_size')} px", seed))  # fmt: skip
            continue
        kept.append((name, {**attrs, "_joints": int(group["joint_positions"].shape[1])}))
    joints = Counter(a["_joints"] for _, a in kept).most_common(1)
    seeds: dict[int, str] = {}
    seen: dict[tuple, str] = {}
    for name, attrs in kept:
        where, seed = f"{store.path}: episode {name}", int(attrs["seed"])
        if joints and attrs["_joints"] != joints[0][0]:
            faults.append(Fault(name, "joints", f"{where} has {attrs['_joints']} joints, the other episodes "
                                f"{joints[0][0]}", seed))  # fmt: skip
            continue
        if seed in seeds:
            faults.append(Fault(name, "duplicate_seed", f"{where} repeats seed {seed} of episode {seeds[seed]}", seed))
            continue
        key = _content_key(attrs)
        if key is not None and key in seen:
            faults.append(Fault(name, "identical", f"{where} (seed {seed}) has the same arrays as episode "
                                f"{seen[key]}: a copy", seed))  # fmt: skip
            continue
        seeds[seed] = name
        if key is not None:
            seen[key] = name
    return sorted(faults, key=lambda f: f.episode)


def quarantine(store: EpisodeStore, fault: Fault) -> Path:
    """Move ``fault``'s episode to ``STORE/quarantine/`` (a free name), with a note beside it."""
    folder = store.path / QUARANTINE
    folder.mkdir(exist_ok=True)
    dest, k = folder / fault.episode, 1
    while dest.exists():
        dest, k = folder / f"{fault.episode}.{k}", k + 1
    shutil.move(str(store.path / "episodes" / fault.episode), str(dest))
    note = {**fault.to_dict(), "moved": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"), "to": dest.name}
    (folder / f"{dest.name}.note.json").write_text(json.dumps(note, indent=1))
    return dest


def metadata_lost(path: str | Path) -> bool:
    """``path`` has an ``episodes/`` folder but its top-level metadata is missing or unreadable."""
    path = Path(path)
    if not (path / "episodes").is_dir():
        return False
    try:
        return META_KEY not in json.loads((path / "zarr.json").read_text()).get("attributes", {})
    except (OSError, ValueError, AttributeError):
        return True


def rebuild_metadata(
    path: str | Path, task: str, robot: str, cameras, image_size: int, frame_stride: int, robot_only: bool = False
) -> dict:
    """Write the lost top-level metadata of the store at ``path`` from its episodes' own attributes.

    Every complete episode must hold ``task`` and ``robot``, every camera of ``cameras`` at
    ``image_size`` px, camera frames every ``frame_stride`` steps (besides its keyframes) and the
    simulator's arrays unless ``robot_only``; else a :class:`DatasetError` says which episode disagrees
    and nothing is written. An unreadable top-level ``zarr.json`` is kept beside as ``zarr.json.damaged``.
    """
    zarr, path = _zarr(), Path(path)
    folder = path / "episodes"
    names = sorted(p.name for p in folder.iterdir() if (p / "zarr.json").is_file()) if folder.is_dir() else []
    complete = []
    for name in names:
        g = zarr.open_group(str(folder / name), mode="r")
        attrs = dict(g.attrs)
        if not attrs.get("complete"):
            continue
        where = f"cannot rebuild the metadata of {path}: episode {name}"
        for key, want in (("task", task), ("robot", robot)):
            if attrs.get(key) != want:
                raise DatasetError(
                    f"{where} holds {key} {attrs.get(key)!r}, not {want!r}; pass the store's own --{key}"
                )
        for cam in cameras:
            if f"cameras/{cam}/rgb" not in g:
                raise DatasetError(f"{where} has no camera {cam!r}; pass the --cameras it was collected with")
        size = _image_size(g, cameras)
        if size is not None and size != image_size:
            raise DatasetError(f"{where} holds {size} px images; pass --image-size {size}")
        frames = set(int(s) for s in g["frame_steps"][:]) - set(int(k) for k in g["keyframes"][:])
        if cameras and any(s % frame_stride for s in frames):
            raise DatasetError(f"{where} has camera frames off a stride of {frame_stride}; pass its --frame-stride")
        has_objects = "object_state" in attrs.get("digests", {"object_state": None})
        if has_objects == robot_only:
            how = "without --robot-only; resume without it" if has_objects else "with --robot-only; resume with it"
            raise DatasetError(f"{where} was collected {how}")
        complete.append(name)
    if not complete:
        raise DatasetError(f"cannot rebuild the metadata of {path}: it holds no complete episode; collect it anew")
    meta = {**new_meta(task, robot, cameras, image_size, frame_stride), "rebuilt_from_episodes": len(complete)}
    top = path / "zarr.json"
    if top.exists():
        try:
            json.loads(top.read_text())
        except ValueError:
            top.rename(path / "zarr.json.damaged")
    meta["robot_only"] = bool(robot_only)
    root = zarr.open_group(str(path), mode="a")
    if "episodes" not in root:
        root.create_group("episodes")
    root.attrs[META_KEY] = meta
    return meta


def _seed_of(store: EpisodeStore, name: str) -> int | None:
    try:
        return int(store.episode_attrs(name)["seed"])
    except Exception:  # noqa: BLE001 - unreadable attributes
        return None


def _image_size(group, cameras) -> int | None:
    for cam in cameras:
        key = f"cameras/{cam}/rgb"
        if key in group:
            return int(group[key].shape[1])
    return None


def _content_key(attrs: dict) -> tuple | None:
    """The digests of an episode's robot arrays: equal for a copy, whatever seed its attributes claim."""
    digests = attrs.get("digests")
    if not digests:
        return None
    return tuple(digests.get(k) for k in ("joint_positions", "tool_poses", "commanded_joints"))

"""The body in a photo: pose and hand keypoints, and the feature the body cue reads from them.

What a render and a photograph share is the geometry of the interaction: where the hands and the body are
against the object box. :class:`KeypointReader` reads a person's pose (33 landmarks) and up to two hands
(21 landmarks each) with MediaPipe's pose and hand models, which ship inside the ``mediapipe`` wheel
(Apache-2.0; ``pip install 'iag-explore[body]'``). :func:`body_feature` turns them into a fixed-length
vector about the object box, which :class:`iag.network.body_head.BodyHead` reads. The same reader runs on
SynthPIAD's renders (to train the head) and on photos, so both sides see the same detector.

Without ``mediapipe`` everything else works: :func:`keypoint_reader` says why it cannot read bodies and the
photo is grounded without the body. A dataset may carry its images' keypoints, read once, in a
:class:`KeypointFile` (``keypoints.npz``; the bundled SynthPIAD does): :class:`BodyReading` takes them from
there, so MediaPipe loads only for an image the file does not have.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import logging
import math
import os
import sys
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from PIL import Image

from iag.atomic import atomic_path
from iag.constants import BODY_FEATURES
from iag.errors import IagError

__all__ = ["Keypoints", "KeypointReader", "BodyModelError", "keypoint_reader", "body_feature", "BODY_FEATURES",
           "NO_KEYPOINTS", "MEDIAPIPE_VERSION", "BodyReading", "KeypointFile", "KEYPOINT_FILE"]

log = logging.getLogger(__name__)

MEDIAPIPE_VERSION = "0.10.14"
"""The ``mediapipe`` release whose pose and hand models the bundled body head was trained with."""

# MediaPipe pose landmarks read (of 33): nose, shoulders, elbows, wrists, hips, knees, ankles, as (left, right)
# pairs after the nose.
NOSE = 0
PAIRS = ((11, 12), (13, 14), (15, 16), (23, 24), (25, 26), (27, 28))
SHOULDER, ELBOW, WRIST, HIP, KNEE, ANKLE = range(6)
VISIBLE = 0.5  # a pose landmark counts when MediaPipe's visibility is at least this
HAND_TIPS = (4, 8, 12, 16, 20)  # thumb to little finger tips; landmark 0 is the wrist, 9 the middle knuckle


class BodyModelError(IagError):
    """The keypoint models cannot run here: ``mediapipe`` is missing, another release, or its models are damaged."""


class Keypoints(NamedTuple):
    """What :class:`KeypointReader` found in one image (pixels of that image).

    ``pose [33, 3]``: x, y and visibility of each pose landmark, or None (no person found);
    ``pose_world [33, 3]``: the same landmarks in metres about the hips (camera-aligned), or None;
    ``hands [H, 21, 2]``: x, y of each found hand's landmarks (H = 0, 1 or 2).
    """

    pose: np.ndarray | None
    pose_world: np.ndarray | None
    hands: np.ndarray

    @property
    def found(self) -> bool:
        return self.pose is not None or len(self.hands) > 0


NO_KEYPOINTS = Keypoints(None, None, np.zeros((0, 21, 2), dtype=np.float32))
"""What a flat image (:data:`iag.inference.GREY`) gives: no person, no hands."""


class KeypointReader:
    """MediaPipe's pose (``pose_landmark_full``) and hand models, run on still images.

    ``read(image)`` is thread-safe (one image at a time: MediaPipe's graphs are not re-entrant).
    """

    def __init__(self) -> None:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                import mediapipe
                from mediapipe.python.solutions import hands, pose
        except ImportError as exc:
            raise BodyModelError(
                f"the body cue needs mediapipe {MEDIAPIPE_VERSION} (pip install 'iag-explore[body]'): {exc}") from None
        version = getattr(mediapipe, "__version__", "unknown")
        if version != MEDIAPIPE_VERSION:
            raise BodyModelError(f"the body cue needs mediapipe {MEDIAPIPE_VERSION}, found {version} "
                                 f"(later releases ship no pose or hand models): pip install mediapipe=={MEDIAPIPE_VERSION}")
        try:
            # MediaPipe's graphs print their start-up notes (TensorFlow Lite, absl) from native code as they load
            # their models, on the first image; load them here, on a blank one, with those notes silenced.
            with _native_stderr_silenced(), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                self._pose = pose.Pose(static_image_mode=True, model_complexity=1, enable_segmentation=False)
                self._hands = hands.Hands(static_image_mode=True, max_num_hands=2, model_complexity=1)
                blank = np.zeros((64, 64, 3), dtype=np.uint8)
                self._pose.process(blank)
                self._hands.process(blank)
        except Exception as exc:  # MediaPipe raises RuntimeError or its own types for unreadable model files
            raise BodyModelError(
                f"mediapipe {version} at {os.path.dirname(mediapipe.__file__)}: its pose or hand model could not be "
                f"loaded ({type(exc).__name__}: {str(exc).strip()[:300]}); reinstall it "
                f"(pip install --force-reinstall mediapipe=={MEDIAPIPE_VERSION})") from None
        # Protobuf's deprecation note, which MediaPipe's results trigger on every image: one filter for the process
        # (warnings.catch_warnings around each read would swap the filters under other threads).
        warnings.filterwarnings("ignore", message=r"SymbolDatabase\.GetPrototype\(\) is deprecated", category=UserWarning)
        self._lock = threading.Lock()

    def read(self, image: Image.Image) -> Keypoints:
        """The keypoints of an RGB ``image``, in its own pixels."""
        rgb = np.ascontiguousarray(np.asarray(image.convert("RGB")))
        height, width = rgb.shape[:2]
        with self._lock:
            pose = self._pose.process(rgb)
            hands = self._hands.process(rgb)
        body = world = None
        if pose.pose_landmarks is not None:
            body = np.array([(p.x * width, p.y * height, p.visibility) for p in pose.pose_landmarks.landmark],
                            dtype=np.float32)
            if pose.pose_world_landmarks is not None:
                world = np.array([(p.x, p.y, p.z) for p in pose.pose_world_landmarks.landmark], dtype=np.float32)
        found = [np.array([(p.x * width, p.y * height) for p in h.landmark], dtype=np.float32)
                 for h in (hands.multi_hand_landmarks or [])]
        return Keypoints(body, world, np.stack(found) if found else NO_KEYPOINTS.hands)


@contextlib.contextmanager
def _native_stderr_silenced() -> Iterator[None]:
    """File descriptor 2 on /dev/null for the block (what native libraries print there; Python's own
    stderr is flushed first and restored after)."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


_READERS: dict[int, KeypointReader | BodyModelError] = {}  # one per process (a forked worker makes its own)
_READER_LOCK = threading.Lock()


def keypoint_reader() -> KeypointReader:
    """This process's one :class:`KeypointReader` (its models load once, about a second);
    raises :class:`BodyModelError`, the same one every time, when it cannot run here."""
    pid = os.getpid()
    with _READER_LOCK:
        if pid not in _READERS:
            try:
                _READERS[pid] = KeypointReader()
            except BodyModelError as exc:
                _READERS[pid] = exc
        reader = _READERS[pid]
    if isinstance(reader, BodyModelError):
        raise reader
    return reader


class BodyReading:
    """The keypoints of images for one reader of bodies (a :class:`iag.inference.Grounder`, a
    :class:`iag.data.piad_dataset.PiadDataset`): from ``known`` (a dataset's :class:`KeypointFile`) where it
    has the image, else by MediaPipe (:func:`keypoint_reader`, loaded on the first image that needs it).

    Where MediaPipe cannot run, :meth:`read` returns None, logs why once (``what`` names what is read without
    the body) and keeps it in :attr:`problem`.
    """

    def __init__(self, what: str = "photos", known: KeypointFile | None = None):
        self.what = what
        self.known = known
        self.problem: str | None = None

    def read(self, image: Image.Image, path: str | Path | None = None) -> Keypoints | None:
        """The keypoints of ``image`` (read from the file ``path``, when it is one), or None where they cannot be read."""
        if path is not None and self.known is not None:
            found = self.known.get(path)
            if found is not None:
                return found
        try:
            return keypoint_reader().read(image)
        except BodyModelError as exc:
            if self.problem is None:
                log.warning("%s are read without the body: %s", self.what, exc)
            self.problem = str(exc)
            return None


KEYPOINT_FILE = "keypoints.npz"
"""The name of a dataset's :class:`KeypointFile`, in its root (the folder holding ``Seen/`` and ``Unseen/``)."""


class KeypointFile:
    """A dataset's images' keypoints, read once by MediaPipe and kept in ``ROOT/keypoints.npz``.

    Each image is named by its path under ``ROOT`` and its bytes' SHA-256, so an image changed since is read
    again rather than taken from here; a file of another MediaPipe release is not used at all.
    """

    def __init__(self, root: Path, entries: dict[str, tuple[str, Keypoints]]):
        self.root = Path(root)
        self._entries = entries

    def __len__(self) -> int:
        return len(self._entries)

    @classmethod
    def near(cls, folder: str | Path) -> KeypointFile | None:
        """The keypoint file of the dataset at ``folder`` (its root, or one of its setting folders), or None
        where there is none or it cannot be used (said in the log, naming the file)."""
        folder = Path(folder)
        for root in (folder, folder.parent):
            path = root / KEYPOINT_FILE
            if path.is_file():
                try:
                    return cls.read(path)
                except (IagError, OSError, ValueError, KeyError) as exc:
                    log.warning("%s: not used, its images' keypoints are read again: %s", path, exc)
                    return None
        return None

    @classmethod
    def read(cls, path: str | Path) -> KeypointFile:
        """Read ``path`` (see :meth:`write`); raises :class:`BodyModelError` for another MediaPipe release's."""
        path = Path(path)
        with np.load(path, allow_pickle=False) as data:
            version = str(data["mediapipe"])
            if version != MEDIAPIPE_VERSION:
                raise BodyModelError(f"{path}: read by mediapipe {version}, this release reads {MEDIAPIPE_VERSION}")
            names, digests = data["names"].tolist(), data["digests"].tolist()
            pose, world, hands, counts = data["pose"], data["world"], data["hands"], data["hand_count"]
        if not len(names) == len(digests) == len(pose) == len(world) == len(hands) == len(counts):
            raise ValueError("its arrays differ in length")
        entries = {}
        for k, name in enumerate(names):
            found = not np.isnan(pose[k]).all()
            entries[name] = (digests[k], Keypoints(pose[k] if found else None,
                                                   world[k] if found and not np.isnan(world[k]).all() else None,
                                                   hands[k, :int(counts[k])]))
        return cls(path.parent, entries)

    def get(self, image_path: str | Path) -> Keypoints | None:
        """The keypoints of the image file ``image_path``, or None where this file does not have that image as it
        is now (not under the root, not in the file, or its bytes changed)."""
        try:
            name = _entry_name(self.root, image_path)
        except ValueError:
            return None
        entry = self._entries.get(name)
        if entry is None:
            return None
        try:
            digest = hashlib.sha256(Path(image_path).read_bytes()).hexdigest()
        except OSError:
            return None
        return entry[1] if digest == entry[0] else None

    @staticmethod
    def write(root: str | Path, images: Sequence[str | Path], read: Callable[[Path], Keypoints],
              progress: Callable[[int, int], None] | None = None) -> Path:
        """Read the keypoints of ``images`` (files under ``root``) with ``read`` and write them to
        ``root/keypoints.npz`` (atomically); returns its path."""
        root = Path(root)
        if not images:
            raise BodyModelError(f"{root}: no images to read the keypoints of")
        names, digests, pose, world, hands, counts = [], [], [], [], [], []
        nan = np.full((33, 3), np.nan, dtype=np.float32)
        for k, image in enumerate(images):
            image = Path(image)
            found = read(image)
            names.append(_entry_name(root, image))
            digests.append(hashlib.sha256(image.read_bytes()).hexdigest())
            pose.append(nan if found.pose is None else found.pose)
            world.append(nan if found.pose_world is None else found.pose_world)
            padded = np.full((2, 21, 2), np.nan, dtype=np.float32)
            padded[:min(len(found.hands), 2)] = found.hands[:2]
            hands.append(padded)
            counts.append(min(len(found.hands), 2))
            if progress is not None:
                progress(k + 1, len(images))
        buffer = io.BytesIO()
        np.savez_compressed(buffer, mediapipe=np.array(MEDIAPIPE_VERSION), names=np.array(names, dtype=str),
                            digests=np.array(digests, dtype=str), pose=np.stack(pose).astype(np.float32),
                            world=np.stack(world).astype(np.float32), hands=np.stack(hands).astype(np.float32),
                            hand_count=np.array(counts, dtype=np.int64))
        path = root / KEYPOINT_FILE
        with atomic_path(path) as tmp:
            tmp.write_bytes(buffer.getvalue())
        return path


def _entry_name(root: Path, image: str | Path) -> str:
    """How a :class:`KeypointFile` names ``image``: its path under ``root`` (raises ValueError outside it)."""
    return Path(image).resolve().relative_to(Path(root).resolve()).as_posix()


# -- the feature --------------------------------------------------------------



def _cos_angle(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """Cosine of the angle at ``b`` between ``a`` and ``c`` (1 folded shut, -1 straight)."""
    u, v = a - b, c - b
    n = float(np.linalg.norm(u) * np.linalg.norm(v))
    return float(u @ v) / n if n > 1e-9 else 0.0


def body_feature(keypoints: Keypoints, subject_box, object_box) -> np.ndarray | None:
    """``[BODY_FEATURES]`` float32: the keypoints against the object box, or None when nothing was found.

    Boxes are ``x1, y1, x2, y2`` in the image's pixels (the subject may be None). Positions are taken about
    the object box's centre in units of its longer half-side, mirrored so that the person stands left of
    the object (a photo and its mirror give the same vector), and the left / right joints are ordered
    near side first (the side whose wrist is nearer the object). Layout:

    - ``[0:4]``: a person found, hands found (0, 1, 2 as 0, 0.5, 1), the subject box's centre about the
      object box (``[64]``: log of the subject box's longer side over the object box's);
    - ``[4:30]``: the nose and the six near / far joint pairs (shoulder, elbow, wrist, hip, knee, ankle),
      x, y each, 0 where not visible; ``[30:43]`` their visibility flags;
    - ``[43:51]``: from the metric pose, the cosines of the elbows, hips (shoulder-hip-knee) and knees,
      near then far, and the torso's direction in the image (hips to shoulders, a unit vector);
    - ``[51:64]``: the hand nearer the object centre and the other one: centre x, y, log size over the
      object box's, openness (fingertips' spread over the palm's length), inside the object box (1 / 0),
      a flag; and the nearest fingertip's distance to the object box's centre.
    """
    if not keypoints.found:
        return None
    ox1, oy1, ox2, oy2 = (float(v) for v in object_box)
    centre = np.array([(ox1 + ox2) / 2, (oy1 + oy2) / 2], dtype=np.float64)
    scale = max(ox2 - ox1, oy2 - oy1, 1.0) / 2
    pose = keypoints.pose
    # Which way to mirror: the person (or their hands) left of the object.
    if pose is not None:
        anchor = pose[[11, 12, 23, 24], :2].mean(axis=0)
    else:
        anchor = keypoints.hands[:, 0].mean(axis=0)
    mirror = -1.0 if anchor[0] > centre[0] else 1.0

    def about(xy: np.ndarray) -> np.ndarray:
        rel = (np.asarray(xy, dtype=np.float64)[..., :2] - centre) / scale
        rel[..., 0] *= mirror
        return np.clip(rel, -6.0, 6.0)

    out = np.zeros(BODY_FEATURES, dtype=np.float64)
    out[0] = pose is not None
    out[1] = min(len(keypoints.hands), 2) / 2
    if subject_box is not None and (subject_box[2] - subject_box[0]) > 0:
        sx1, sy1, sx2, sy2 = (float(v) for v in subject_box)
        out[2:4] = about(np.array([(sx1 + sx2) / 2, (sy1 + sy2) / 2]))
        out[64] = math.log(max(sx2 - sx1, sy2 - sy1, 1.0) / (2 * scale))
    if pose is not None:
        rel = about(pose[:, :2])
        seen = pose[:, 2] >= VISIBLE
        wrists = PAIRS[WRIST]
        dist = [np.linalg.norm(rel[j]) if seen[j] else np.inf for j in wrists]
        near = 0 if dist[0] <= dist[1] else 1
        order = [NOSE] + [j for pair in PAIRS for j in (pair[near], pair[1 - near])]
        for k, j in enumerate(order):
            if seen[j]:
                out[4 + 2 * k: 6 + 2 * k] = rel[j]
                out[30 + k] = 1.0
        if keypoints.pose_world is not None:
            w = keypoints.pose_world.astype(np.float64)
            for k, side in enumerate((near, 1 - near)):
                sh, el, wr, hp, kn, an = (w[pair[side]] for pair in PAIRS)
                out[43 + k] = _cos_angle(sh, el, wr)
                out[45 + k] = _cos_angle(sh, hp, kn)
                out[47 + k] = _cos_angle(hp, kn, an)
        torso = rel[[11, 12]].mean(axis=0) - rel[[23, 24]].mean(axis=0)
        norm = float(np.linalg.norm(torso))
        if norm > 1e-6:
            out[49:51] = torso / norm
    hands = sorted(keypoints.hands, key=lambda h: float(np.linalg.norm(about(h.mean(axis=0)))))[:2]
    tip_distance = 6.0
    for k, hand in enumerate(hands):
        rel = about(hand)
        palm = float(np.linalg.norm(rel[9] - rel[0]))
        spread = float(np.linalg.norm(rel[list(HAND_TIPS)] - rel[list(HAND_TIPS)].mean(axis=0), axis=1).mean())
        base = 51 + 6 * k
        out[base: base + 2] = rel.mean(axis=0)
        out[base + 2] = math.log(max(float(np.ptp(rel, axis=0).max()), 1e-3))
        out[base + 3] = spread / palm if palm > 1e-6 else 0.0
        out[base + 4] = float(np.all(np.abs(rel.mean(axis=0)) <= 1.0))
        out[base + 5] = 1.0
        tip_distance = min(tip_distance, float(np.linalg.norm(rel[list(HAND_TIPS)], axis=1).min()))
    out[63] = tip_distance
    return out.astype(np.float32)

"""What every client shares: the models (each a :class:`iag.Grounder`), the dataset index and the caches.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
from PIL import Image

from iag.errors import InputError
from iag.inference import Grounder, Grounding, KeypointFile, Keypoints, PreparedCloud, PreparedImage, image_tensor
from iag.data.io import BoxPair, check_boxes, load_image, read_labelme_boxes, read_piad_points

from explorer.catalog import CloudItem, DatasetCatalog, ImageItem
from explorer.cache import LruCache
from explorer.inputs import CloudData, ImageData

log = logging.getLogger(__name__)


class ExplorerContext:
    """Resources every client shares: models, the dataset index, caches.

    Args:
        grounders: model name -> :class:`Grounder` (the first is the default).
        catalog: the dataset index, or None to work from uploads only.
        cache_size: files and encodings kept in memory (an encoding of the bundled model is about 2 MB, an image
            about 1.5 MB; 32 hold a study's 24 clouds and what a few tabs have on show).

    The networks run one at a time (a lock), so grounding times are those of
    one request and concurrent clients queue rather than thrash the CPU.
    """

    def __init__(self, grounders: Mapping[str, Grounder], catalog: DatasetCatalog | None, *, cache_size: int = 32):
        if not grounders:
            raise InputError("grounders: expected at least one model")
        self.grounders: dict[str, Grounder] = dict(grounders)
        self.catalog = catalog
        self._model_lock = threading.Lock()
        self._files = LruCache(cache_size)
        self._encodings = LruCache(cache_size)
        self._upload_ids = itertools.count(1)
        self.results_sources = None  # the Results tab's checkpoint files and cache (explorer.panels.results.ResultsSources)
        self._keypoint_thread: ThreadPoolExecutor | None = None  # made on the first image a model reads the body of
        self._keypoint_lock = threading.Lock()
        # The dataset's images' keypoints, read once (the bundled SynthPIAD has them): MediaPipe loads only for others.
        self._known_keypoints = None
        if catalog is not None and self.body_grounder() is not None:
            self._known_keypoints = KeypointFile.near(catalog.root)

    def page_text(self, text: str) -> str:
        """``text`` as the page may show it: the server's folders (the dataset's, the results cache, the folder the
        app started in, the home folder) named by their last part only, so that no server path reaches a browser."""
        folders = []
        if self.catalog is not None:
            folders.append(Path(self.catalog.root))
        cache = getattr(getattr(self.results_sources, "cache", None), "folder", None)
        if cache is not None:
            folders.append(Path(cache))
        folders += [Path.cwd(), Path.home()]
        for folder in sorted({f.resolve() for f in folders} | set(folders), key=lambda f: -len(str(f))):
            if len(folder.parts) > 1:  # never the file system's root
                text = text.replace(str(folder) + "/", folder.name + "/").replace(str(folder), folder.name)
        return text

    @property
    def model_names(self) -> tuple[str, ...]:
        return tuple(self.grounders)

    @property
    def default_model(self) -> str:
        return next(iter(self.grounders))

    def upload_key(self, name: str) -> tuple[str, int, str]:
        """A cache key no other upload shares."""
        return ("upload", next(self._upload_ids), name)

    # -- files -------------------------------------------------------------

    def dataset_image(self, item: ImageItem) -> ImageData:
        """Read (once, cached) a dataset image and its boxes.

        Raises:
            IagError: the image or its box file cannot be read, or the boxes do not fit it.
        """

        def read() -> ImageData:
            image = load_image(item.path)
            boxes = None
            if item.box_path is not None:
                boxes = check_boxes(read_labelme_boxes(item.box_path), image.size, name=f"boxes of {item.path.name}")
            return ImageData(item.name, image, image_tensor(image), "dataset", item.affordance, item.object_class, boxes,
                             item.path)

        return self._files.get(("image", item.path), read)

    def dataset_cloud(self, item: CloudItem) -> CloudData:
        """Read (once, cached) a dataset point file with its labels."""

        def read() -> CloudData:
            piad = read_piad_points(item.path)
            return CloudData(("cloud", item.path), item.name, piad.points, piad.labels, piad.object_class, "dataset")

        return self._files.get(("cloud", item.path), read)

    # -- network -----------------------------------------------------------

    def grounder(self, model: str) -> Grounder:
        try:
            return self.grounders[model]
        except KeyError:
            raise InputError(f"model {model!r}: expected one of {', '.join(self.grounders)}") from None

    def body_grounder(self) -> Grounder | None:
        """The first grounder whose model reads the body in the photo (IAGConfig.body_cue), or None."""
        return next((g for g in self.grounders.values() if g.model.body_head is not None), None)

    @property
    def body_problem(self) -> str | None:
        """Why photos are read without the body, when a model has a body cue and its keypoint models cannot run."""
        grounder = self.body_grounder()
        return None if grounder is None else grounder.body_problem

    def keypoints(self, image: ImageData) -> Future[Keypoints | None] | None:
        """``image``'s pose and hand keypoints when a model has a body cue (else None): the dataset's keypoint
        file's where it has the image, else read once per image, on the context's one keypoint thread, so that the
        image trunk runs meanwhile (the grounder waits for them after the trunk)."""
        grounder = self.body_grounder()
        if grounder is None:
            return None
        with self._keypoint_lock:
            if not image.body and self._known_keypoints is not None and image.path is not None:
                known = self._known_keypoints.get(image.path)
                if known is not None:
                    image.body.append(Future())
                    image.body[0].set_result(known)
            if not image.body:
                if self._keypoint_thread is None:
                    self._keypoint_thread = ThreadPoolExecutor(1, thread_name_prefix="keypoints")
                image.body.append(self._keypoint_thread.submit(grounder.read_keypoints, image.image))
            return image.body[0]

    def prepare_image(self, image: ImageData, boxes: BoxPair, *, name: str = "boxes") -> PreparedImage:
        """The network inputs of ``image`` with ``boxes``, its keypoints included where a model reads them."""
        return Grounder.prepare_tensor(image.tensor, image.size, boxes, name=name, keypoints=self.keypoints(image))

    def prepared_cloud(self, cloud: CloudData, model: str) -> PreparedCloud:
        """``cloud`` resampled, normalised and encoded by ``model`` (cached per cloud and model)."""
        grounder = self.grounder(model)

        def encode() -> PreparedCloud:
            started = time.perf_counter()
            with self._model_lock:
                prepared = grounder.prepare_cloud(cloud.points)
            log.info("encoded %s with %s in %.0f ms", cloud.name, model, 1000 * (time.perf_counter() - started))
            return prepared

        return self._encodings.get((model, cloud.key), encode)

    @contextlib.contextmanager
    def networks(self) -> Iterator[None]:
        """Hold the networks for a batch of groundings (a study): other clients queue as for one grounding."""
        with self._model_lock:
            yield

    def ground(self, image: PreparedImage, cloud: PreparedCloud, model: str) -> tuple[Grounding, float]:
        """Ground one image on one prepared cloud; also the seconds it took (lock wait excluded)."""
        grounder = self.grounder(model)
        with self._model_lock:
            started = time.perf_counter()
            result = grounder.ground(image, cloud)
            seconds = time.perf_counter() - started
        return result, seconds

    def warm_up(self, image: ImageData | None = None, cloud: CloudData | None = None) -> None:
        """Run every model twice, so that a client's first grounding is as fast as the rest.

        With a dataset sample given, its cloud is encoded (and cached) for every
        model on the way; otherwise a random cloud and image are used.
        """
        rng = np.random.default_rng(0)
        if image is None:
            picture = Image.fromarray(rng.integers(0, 255, size=(64, 64, 3), dtype=np.uint8))
            boxes = BoxPair(object=(8.0, 8.0, 56.0, 56.0))
            image = ImageData("warm-up", picture, image_tensor(picture), "warm-up", boxes=boxes)
        boxes = image.boxes or BoxPair(object=(0.0, 0.0, float(image.size[0]), float(image.size[1])))
        prepared_image = self.prepare_image(image, boxes)
        for name in self.grounders:
            if cloud is None:
                with self._model_lock:
                    prepared = self.grounders[name].prepare_cloud(rng.normal(size=(2048, 3)).astype(np.float32))
            else:
                prepared = self.prepared_cloud(cloud, name)
            for _ in range(2):
                self.ground(prepared_image, prepared, name)
            log.info("warmed up %s", name)

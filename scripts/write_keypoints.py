"""Read the pose and hand keypoints of a dataset's images once and keep them beside it (``DATA/keypoints.npz``).

    python scripts/write_keypoints.py DATA

``DATA`` is a PIAD-format root (the folder holding ``Seen/`` and ``Unseen/``). A model with a body cue then takes
these images' keypoints from the file (in ``iag-explore``, ``iag-eval`` and the Results tab) and loads MediaPipe
only for an image the file does not have; an image changed since it was read is read again
(:class:`iag.data.keypoints.KeypointFile`). Needs the ``body`` extra (mediapipe).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tqdm import tqdm  # noqa: E402

from iag.constants import SETTINGS  # noqa: E402
from iag.data.io import load_image  # noqa: E402
from iag.data.keypoints import KeypointFile, keypoint_reader  # noqa: E402
from iag.errors import IagError  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("data", type=Path, help="a PIAD-format root (holding Seen/ and Unseen/)")
    args = parser.parse_args(argv)
    images = sorted(p for setting in SETTINGS for p in (args.data / setting / "Img").rglob("*")
                    if p.suffix.lower() in (".jpg", ".jpeg", ".png"))
    try:
        if not images:
            raise IagError(f"{args.data}: no images under {'/Img or '.join(SETTINGS)}/Img")
        reader = keypoint_reader()
        with tqdm(total=len(images), desc="keypoints", unit="image") as bar:
            path = KeypointFile.write(args.data, images, lambda p: reader.read(load_image(p)),
                                      progress=lambda done, total: bar.update(1))
    except IagError as exc:
        print(f"write_keypoints: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({len(images)} images)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

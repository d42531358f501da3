"""The Results tab's checkpoint files, results cache and the folders its path field may read.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from iag.errors import InputError
from iag.evaluation.results import CheckpointFile, ResultsCache, default_cache_dir

from explorer.session import ClientSession

__all__ = ["ResultsSources", "results_sources"]


@dataclass
class ResultsSources:
    """What the Results tab shares between browser tabs: each model's checkpoint file, and the cache.

    ``roots`` are the folders whose files the "Results file" path field may
    read (the data folder, the cache, the folder the server started in):
    anyone who can reach the app types that path, so it must not open any
    file the server can read. Other files come as uploads.
    """

    checkpoints: dict[str, CheckpointFile]
    cache: ResultsCache
    roots: tuple[Path, ...] = ()

    @classmethod
    def open(cls, names, paths, cache_dir: str | Path | None = None, *, data: str | Path | None = None) -> ResultsSources:
        """``cache_dir`` None: the user's cache folder (:func:`iag.evaluation.results.default_cache_dir`); ``data`` the data folder."""
        folder = default_cache_dir() if cache_dir is None else Path(cache_dir)
        roots = tuple(Path(p).expanduser().resolve() for p in (data, folder, Path.cwd()) if p is not None)
        return cls({name: CheckpointFile(path) for name, path in zip(names, paths)}, ResultsCache(folder), roots)

    def readable(self, text: str) -> Path:
        """The file typed as ``text`` (relative: to the server's starting folder), if it lies under one of :attr:`roots`.

        Raises:
            InputError: the file lies elsewhere (a link out of the roots counts as elsewhere); the message says where
                the field may read and that an upload reads any file.
        """
        path = Path(text.strip()).expanduser()
        start = self.roots[-1] if self.roots else Path.cwd()
        resolved = (path if path.is_absolute() else start / path).resolve()
        if any(resolved.is_relative_to(root) for root in self.roots):
            return resolved
        raise InputError(  # no server path in the message: it is shown in the page
            f"{path.name}: the path field reads only files under the data folder, the results cache or the folder "
            "iag-explore started in, since anyone who reaches the app can type a path; "
            "upload the file instead, or move it there"
        )


def results_sources(session: ClientSession) -> ResultsSources | None:
    """The Results tab's files and cache, shared by every browser tab (None without a dataset)."""
    return getattr(session.context, "results_sources", None)

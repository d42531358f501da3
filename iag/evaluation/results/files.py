"""Reading back what ``iag-eval --out`` wrote, checked against the expected dataset, split and checkpoint."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from iag.constants import SETTINGS
from iag.errors import FileFormatError, InputError
from iag.evaluation.results.keys import MAX_RESULTS_BYTES, ResultsKey, corruption_label, data_root
from iag.evaluation.results.split import SplitResults


def _fail(path: Path, problem: str) -> FileFormatError:
    return FileFormatError(path, problem)


def read_eval_results(path: str | Path, expected: ResultsKey | None = None, *, model: str = "",
                      checkpoint: str | Path | None = None) -> SplitResults:
    """Read the ``RESULTS.json`` that ``iag-eval --out`` wrote.

    Args:
        path: the JSON file.
        expected: the key of the dataset, setting, split and checkpoint the
            caller has open; a file made on another one is refused. Its
            corruption is taken from the file. None accepts any.
        model: a display name for the results.
        checkpoint: the open checkpoint's path, compared instead of the hash
            for files written before ``iag-eval`` recorded it.

    Raises:
        FileFormatError: the file cannot be read, is not ``iag-eval``'s, is
            damaged, or was made on another dataset, setting, split or
            checkpoint (the message says which).
    """
    path = Path(path).expanduser()
    try:
        size = path.stat().st_size
        if size > MAX_RESULTS_BYTES:
            raise _fail(path, f"{size:,} bytes, more than the {MAX_RESULTS_BYTES // 1_000_000} MB a results file may have")
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise _fail(path, "no such results file") from None
    except IsADirectoryError:
        raise _fail(path, "is a folder, expected iag-eval's RESULTS.json") from None
    except OSError as exc:
        raise _fail(path, f"cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise _fail(path, "not a UTF-8 text file, expected iag-eval's RESULTS.json") from None
    return parse_eval_results(text, path, expected, model=model, checkpoint=checkpoint)


def parse_eval_results(text: str, path: str | Path, expected: ResultsKey | None = None, *, model: str = "",
                       checkpoint: str | Path | None = None) -> SplitResults:
    """:func:`read_eval_results` of a file's text (an upload), ``path`` naming it in errors."""
    path = Path(path)
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise FileFormatError(path, f"not valid JSON ({exc.msg})", line=exc.lineno) from None
    if not isinstance(document, dict) or not isinstance(document.get("samples"), list) or not isinstance(document.get("eval"), dict):
        raise _fail(path, "not iag-eval's results (expected a JSON object with 'eval' and 'samples', as iag-eval --out writes)")
    info = document["eval"]
    setting, split = info.get("setting"), info.get("split", "test")
    if setting not in SETTINGS:
        raise _fail(path, f"eval.setting is {setting!r}, expected one of {', '.join(SETTINGS)}")
    data = info.get("data")
    if not isinstance(data, str):
        raise _fail(path, "eval.data is missing: the file does not say which dataset it was made on")
    corruption = info.get("corruption")
    try:
        label = None if corruption is None else corruption_label((corruption["kind"], corruption["level"]))
        seed = int(info.get("seed") or 0)
    except (InputError, KeyError, TypeError, ValueError):
        raise _fail(path, f"eval.corruption {corruption!r} is not a corruption iag-eval writes") from None
    sha = document.get("checkpoint_sha256")
    key = ResultsKey(sha if isinstance(sha, str) else "", data_root(data, setting), setting, str(split), label, seed if label else 0)
    if expected is not None:
        problems = []
        if key.data != expected.data:
            problems.append(f"dataset: made on {key.data}, the open dataset is {expected.data}")
        if key.setting != expected.setting:
            problems.append(f"setting: made on {key.setting}, the open one is {expected.setting}")
        if key.split != expected.split:
            problems.append(f"split: made on {key.split}, the open one is {expected.split}")
        if key.checkpoint_sha256:
            if key.checkpoint_sha256 != expected.checkpoint_sha256:
                problems.append(
                    f"checkpoint: made with {document.get('checkpoint')} (sha256 {key.checkpoint_sha256[:12]}), "
                    f"not the open model's (sha256 {expected.checkpoint_sha256[:12]})"
                )
        elif checkpoint is None or str(Path(str(document.get("checkpoint"))).resolve()) != str(Path(checkpoint).resolve()):
            problems.append(
                f"checkpoint: made with {document.get('checkpoint')}, the open model is {checkpoint} "
                "(and the file records no checkpoint hash to tell them apart)"
            )
        if problems:
            raise _fail(path, "refused, made on another " + "; ".join(problems))
        key = replace(key, checkpoint_sha256=expected.checkpoint_sha256)
    try:
        results = SplitResults.from_samples(document["samples"], key=key, model=model, source=str(path),
                                            seconds=float(document.get("seconds") or 0.0))
    except (KeyError, TypeError, ValueError, InputError) as exc:
        raise _fail(path, f"damaged samples ({type(exc).__name__}: {exc}); expected iag-eval's per-sample records") from None
    if not len(results):
        raise _fail(path, "holds no samples")
    return results



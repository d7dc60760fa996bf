"""Small disk helpers for the CLI and report writers: atomic writes, strict JSON, safe paths."""

import json
import math
import os
import uuid
from pathlib import Path

import numpy as np

from piezodesign.errors import DataError

__all__ = ["write_atomic", "dumps_json", "loads_json", "load_json", "safe_output_path"]


def write_atomic(path, data):
    """Write `data` to `path` so that readers see the old or the new file, never a part.

    The data goes to a temporary file in the same folder, which then replaces
    `path`.  On any error the temporary file is removed and an existing file
    at `path` is left untouched.  Missing parent folders are created.

    Parameters
    ----------
    path : str or path-like
        The file to write.
    data : bytes or str
        The content; a str is written as UTF-8.

    Raises
    ------
    OSError
        If the folder cannot be created or the file cannot be written (the earlier file,
        if any, is left as it was).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    try:
        with open(tmp, "xb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def dumps_json(obj, *, sort_keys=False):
    """Serialise to strict JSON (indent 2); numpy scalars and arrays become Python values.

    Parameters
    ----------
    obj : object
        Nested dicts, lists and tuples of str, int, float, bool, None, numpy scalars and
        arrays; int (and numpy int) dict keys become their decimal text.
    sort_keys : bool, optional
        Sort the keys of every dict.

    Returns
    -------
    str
        The JSON text.

    Raises
    ------
    DataError
        If a value is NaN or infinite; the message names its key path, e.g.
        ``metrics.exp41.rms_um is NaN``.
    TypeError
        If a value has no JSON form; the message names its key path.
    """
    return json.dumps(_plain(obj, ""), allow_nan=False, indent=2, sort_keys=sort_keys)


def _plain(obj, path):
    """`obj` as plain JSON-ready Python values, checked to be finite."""
    if isinstance(obj, np.ndarray):
        obj = obj.tolist()
    elif isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, dict):
        return {_plain_key(k, path): _plain(v, f"{path}.{k}" if path else str(k))
                for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v, f"{path}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, float) and not math.isfinite(obj):
        raise DataError(f"{path or 'value'} is {_constant(obj)}: JSON has no non-finite numbers")
    if obj is None or isinstance(obj, (str, int, float)):
        return obj
    raise TypeError(f"{path or 'value'}: {type(obj).__name__} is not JSON serialisable")


def _plain_key(key, path):
    """A dict key as a str; ints (also numpy ints) become their decimal text."""
    key = key.item() if isinstance(key, np.generic) else key
    if isinstance(key, int) and not isinstance(key, bool):
        return str(key)
    if not isinstance(key, str):
        raise TypeError(f"{path or 'value'}: key {key!r} is a {type(key).__name__}, "
                        f"not a str or int")
    return key


def _constant(x):
    return "NaN" if math.isnan(x) else ("Infinity" if x > 0 else "-Infinity")


class _NonFinite:
    """Placeholder for a non-finite number met while parsing, reported with its key path."""

    def __init__(self, text):
        self.text = text


def loads_json(text, source="<string>"):
    """Parse strict JSON: no NaN/Infinity (nor overflowing numbers), no duplicate keys.

    Parameters
    ----------
    text : str
        The JSON text.
    source : str, optional
        What the text came from (a file name), used in the messages.

    Returns
    -------
    object
        The parsed value.

    Raises
    ------
    DataError
        Naming `source` and the key at fault, or the line and column of a syntax error.
    """
    def pairs(items):
        obj = {}
        for key, value in items:
            if key in obj:
                raise DataError(f"{source}: duplicate key {key!r}")
            obj[key] = value
        return obj

    def number(s):
        x = float(s)
        return x if math.isfinite(x) else _NonFinite(s)

    try:
        obj = json.loads(text, object_pairs_hook=pairs, parse_constant=_NonFinite,
                         parse_float=number)
    except json.JSONDecodeError as exc:
        raise DataError(f"{source}, line {exc.lineno}, column {exc.colno}: invalid JSON: "
                        f"{exc.msg}") from None
    _reject_non_finite(obj, "", source)
    return obj


def _reject_non_finite(obj, path, source):
    if isinstance(obj, _NonFinite):
        raise DataError(f"{source}: {path or 'value'} is {obj.text}: non-finite numbers are "
                        f"not allowed")
    if isinstance(obj, dict):
        for key, value in obj.items():
            _reject_non_finite(value, f"{path}.{key}" if path else key, source)
    elif isinstance(obj, list):
        for i, value in enumerate(obj):
            _reject_non_finite(value, f"{path}[{i}]", source)


def load_json(path):
    """Read a strict JSON file (see :func:`loads_json`).

    Parameters
    ----------
    path : str or path-like
        The file, UTF-8.

    Returns
    -------
    object
        The parsed value, as from :func:`loads_json`.

    Raises
    ------
    DataError
        If the file cannot be read or is not strict JSON.
    """
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DataError(f"{path}: cannot read file ({exc})") from None
    return loads_json(text, source=str(path))


def safe_output_path(folder, name):
    """Resolve ``folder/name``, refusing names that escape `folder`.

    Parameters
    ----------
    folder : str or path-like
        The output folder.
    name : str or path-like
        A relative file name inside it (may contain sub-folders).

    Returns
    -------
    pathlib.Path
        The resolved path, inside the resolved `folder`.

    Raises
    ------
    DataError
        If `name` is absolute, empty, or leads outside `folder` (``..`` or a symlink).
    """
    root = Path(folder).resolve()
    if Path(name).is_absolute():
        raise DataError(f"output name {str(name)!r} must be relative to {root}")
    target = (root / name).resolve()
    if target == root or not target.is_relative_to(root):
        raise DataError(f"output name {str(name)!r} escapes the output folder {root} "
                        f"(resolves to {target})")
    return target

"""Loading measured hysteresis data (input command and sensor output over time).

Two file formats are detected automatically:

* CSV with a header row; columns are chosen by name.  The delimiter is a comma,
  or a semicolon or tab when that is what the header uses.
* Headerless whitespace-separated numbers; columns are chosen by 1-based index
  (an int or a digit string such as ``"5"``).

Every problem raises :class:`~piezodesign.errors.DataError` naming the file and
the line (1-based, as in the file), column or option at fault.
"""

import csv
import dataclasses
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from piezodesign.errors import DataError

__all__ = ["Measurement", "load_measurement", "default_dbo_dir", "load_dbo", "dbo_split",
           "DBO_TRAIN_ROWS", "DBO_HOLDOUT_START"]

#: Largest allowed deviation of a time step from the median step, relative.
STEP_RTOL = 1e-3

DBO_ENV_VAR = "PIEZODESIGN_DBO_DIR"
DBO_RATE_HZ = 200.0
_DBO_FILES = {"model": "Model_Vi_Do.dat", "test": "Test_Vi_Do_Di.dat"}
#: The identification split of the DBO record Model_Vi_Do.dat, 0-based rows, stop
#: exclusive: rows 10..4149 train (after the ten-row start-up transient, about 20.7
#: cycles), rows 4150.. validate (about 19.4 cycles, starting at an input minimum).
DBO_TRAIN_ROWS = (10, 4150)
DBO_HOLDOUT_START = 4150


@dataclass(frozen=True, eq=False)
class Measurement:
    """A measured input/output record sampled at a constant rate.

    Parameters
    ----------
    time_s : ndarray
        Sample times in seconds (from 0, or the file's own times).
    input, output : ndarray
        Actuator command and sensor reading, one value per sample.
    sample_rate_Hz : float
        Sampling rate.
    source : str
        Path of the file the data came from.
    input_name, output_name : str
        Column names (header name, or ``"column N"``).

    Raises
    ------
    DataError
        If ``time_s``, ``input`` and ``output`` are not 1-D arrays of one length.
    """

    time_s: np.ndarray
    input: np.ndarray
    output: np.ndarray
    sample_rate_Hz: float
    source: str
    input_name: str
    output_name: str

    def __post_init__(self):
        for name in ("time_s", "input", "output"):
            values = np.array(getattr(self, name), dtype=float)
            values.setflags(write=False)
            object.__setattr__(self, name, values)
        shapes = {self.time_s.shape, self.input.shape, self.output.shape}
        if len(shapes) != 1 or self.time_s.ndim != 1:
            raise DataError(f"{self.source}: time_s, input and output must be 1-D arrays "
                            f"of one length, got shapes {sorted(shapes)}")
        object.__setattr__(self, "sample_rate_Hz", float(self.sample_rate_Hz))

    def __len__(self):
        return len(self.time_s)

    def slice(self, start_row, stop_row):
        """Return rows ``[start_row:stop_row]`` (0-based, Python slice rules).

        Parameters
        ----------
        start_row, stop_row : int or None
            Slice bounds, 0-based; negative values count from the end.

        Returns
        -------
        Measurement
            The selected samples, same rate and source.

        Raises
        ------
        DataError
            If the slice selects no samples.
        """
        rows = range(len(self))[start_row:stop_row]
        if not rows:
            raise DataError(f"{self.source}: rows [{start_row}:{stop_row}] select no samples "
                            f"of {len(self)}")
        part = np.s_[rows.start:rows.stop]
        return dataclasses.replace(self, time_s=self.time_s[part], input=self.input[part],
                                   output=self.output[part])

    def split(self, holdout_fraction):
        """Split by time into ``(train, holdout)``; the holdout is the last part.

        Parameters
        ----------
        holdout_fraction : float
            Share of the samples kept for validation, strictly between 0 and 1.

        Returns
        -------
        (Measurement, Measurement)
            The training part (first samples) and the held-out part.

        Raises
        ------
        DataError
            If the fraction is out of range or leaves a part empty.
        """
        try:
            fraction = float(holdout_fraction)
        except (TypeError, ValueError):
            fraction = math.nan
        if not 0 < fraction < 1:
            raise DataError(f"--holdout (holdout_fraction) must be a number strictly between "
                            f"0 and 1, got {holdout_fraction!r}")
        n_train = round(len(self) * (1 - fraction))
        if not 0 < n_train < len(self):
            raise DataError(f"{self.source}: --holdout (holdout_fraction) {fraction:g} leaves "
                            f"an empty part of {len(self)} samples")
        return self.slice(0, n_train), self.slice(n_train, len(self))


def load_measurement(path, input, output, *, time=None, rate_Hz=None, min_samples=50):
    """Load one input/output measurement from a CSV or headerless numeric file.

    Parameters
    ----------
    path : str or path-like
        The file; it is only read.
    input, output : str or int
        Columns: header names for CSV, 1-based indices for headerless files.
    time : str or int, optional
        Time column in seconds; the rate is derived from it.
    rate_Hz : float, optional
        Sampling rate, when the file has no time column.  Give exactly one of
        `time` and `rate_Hz`.
    min_samples : int
        Fewest samples accepted.

    Returns
    -------
    Measurement

    Raises
    ------
    DataError
        For any unreadable file, bad cell, row, column, option or sampling.
    """
    src = str(path)
    if (time is None) == (rate_Hz is None):
        given = "both" if time is not None else "neither"
        raise DataError(f"{src}: give exactly one of time= (a column) and rate_Hz=, got {given}")
    rate = None if rate_Hz is None else _positive_rate(src, rate_Hz)
    if not (isinstance(min_samples, int) and min_samples >= 2):
        raise DataError(f"{src}: min_samples must be an integer >= 2, got {min_samples!r}")

    lines = _read_lines(path)
    specs = {"input": input, "output": output}
    if time is not None:
        specs["time"] = time
    values, names, labels, line_numbers = _read_columns(src, lines, specs)

    n = len(line_numbers)
    if n < min_samples:
        raise DataError(f"{src}: only {n} samples, need at least min_samples={min_samples}")
    if rate is None:
        rate = _rate_from_time(src, values["time"], labels["time"], line_numbers)
        time_s = values["time"]
    else:
        time_s = np.arange(n) / rate
    for role in ("input", "output"):
        if np.ptp(values[role]) == 0:
            raise DataError(f"{src}, {labels[role]}: {role} is constant ({values[role][0]:g}) "
                            f"over all {n} samples: no excitation")
    return Measurement(time_s=time_s, input=values["input"], output=values["output"],
                       sample_rate_Hz=rate, source=src,
                       input_name=names["input"], output_name=names["output"])


def _positive_rate(src, rate_Hz):
    try:
        rate = float(rate_Hz)
    except (TypeError, ValueError):
        rate = math.nan
    if not (math.isfinite(rate) and rate > 0):
        raise DataError(f"{src}: rate_Hz must be a positive finite number, got {rate_Hz!r}")
    return rate


def _read_lines(path):
    try:
        with open(path, encoding="utf-8-sig", newline="") as f:
            text = f.read()
    except FileNotFoundError:
        raise DataError(f"{path}: file not found") from None
    except UnicodeDecodeError as exc:
        raise DataError(f"{path}: not a UTF-8 text file ({exc.reason} at byte "
                        f"{exc.start})") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read file ({exc.strerror or exc})") from None
    if not text.strip():
        raise DataError(f"{path}: file is empty")
    return text.splitlines()


def _is_number(token):
    try:
        float(token)
    except ValueError:
        return False
    return True


def _read_columns(src, lines, specs):
    """Parse the chosen columns.

    Returns (values, names, labels) by role, and the line numbers of the data rows.
    """
    first = next(i for i, line in enumerate(lines) if line.strip())
    has_header = not any(_is_number(token) for token in lines[first].split())
    if has_header:
        delimiter = max((",", ";", "\t"), key=lines[first].count)
        rows = _rows(lines, first, delimiter)
        header_line, header = next(rows)
        columns = _columns_by_name(src, header_line, header, specs)
        width, width_origin = len(header), f"in the header on line {header_line}"
    else:
        first_line, cells = next(_rows(lines, first, None))
        columns = _columns_by_index(src, first_line, len(cells), specs)
        width, width_origin = len(cells), f"on line {first_line}"
        rows = _rows(lines, first, None)
    names = {role: name for role, (_, name, _) in columns.items()}
    labels = {role: label for role, (_, _, label) in columns.items()}
    for a, b in (("input", "output"), ("time", "input"), ("time", "output")):
        if a in columns and b in columns and columns[a][0] == columns[b][0]:
            raise DataError(f"{src}: {a} and {b} are the same {labels[a]}")

    values = {role: [] for role in columns}
    line_numbers = []
    for line_number, cells in rows:
        if len(cells) != width:
            kind = "short" if len(cells) < width else "long"
            raise DataError(f"{src}, line {line_number}: {kind} row: {len(cells)} cells, "
                            f"expected {width} as {width_origin}")
        for role, (index, _, label) in columns.items():
            values[role].append(_cell(src, line_number, label, cells[index]))
        line_numbers.append(line_number)
    if not line_numbers:
        raise DataError(f"{src}: no data rows after the header on line {first + 1}")
    values = {role: np.array(v) for role, v in values.items()}
    return values, names, labels, np.array(line_numbers)


def _rows(lines, start, delimiter):
    """Yield (1-based line number, stripped cells) of the non-blank lines from `start`."""
    for i in range(start, len(lines)):
        line = lines[i]
        if line.strip():
            if delimiter is None:
                cells = line.split()
            else:
                cells = next(csv.reader([line], delimiter=delimiter, skipinitialspace=True))
            yield i + 1, [cell.strip() for cell in cells]


def _columns_by_name(src, header_line, names, specs):
    seen = set()
    for name in names:
        if name in seen:
            raise DataError(f"{src}, line {header_line}: duplicate column name {name!r} in header")
        seen.add(name)
    listing = ", ".join(map(repr, names))
    columns = {}
    for role, spec in specs.items():
        if not isinstance(spec, str):
            raise DataError(f"{src}: {role}={spec!r}: the file has a header row (line "
                            f"{header_line}), so choose columns by name: {listing}")
        if spec.strip() not in seen:
            raise DataError(f"{src}: {role} column {spec!r} not in the header on line "
                            f"{header_line}; columns are {listing}")
        name = spec.strip()
        columns[role] = (names.index(name), name, f"column {name!r}")
    return columns


def _columns_by_index(src, first_line, width, specs):
    columns = {}
    for role, spec in specs.items():
        if isinstance(spec, str) and spec.strip().isdecimal():
            index = int(spec)
        elif isinstance(spec, (int, np.integer)) and not isinstance(spec, bool):
            index = int(spec)
        else:
            raise DataError(f"{src}: {role}={spec!r}: the file has no header row, so choose "
                            f"columns by 1-based index (an int or a digit string like '5')")
        if index < 1:
            raise DataError(f"{src}: {role} column index {index} is invalid: columns are "
                            f"numbered from 1")
        if index > width:
            raise DataError(f"{src}: {role} column {index} is beyond the row width "
                            f"({width} columns on line {first_line})")
        columns[role] = (index - 1, f"column {index}", f"column {index}")
    return columns


def _cell(src, line_number, label, cell):
    try:
        value = float(cell)
    except ValueError:
        raise DataError(f"{src}, line {line_number}, {label}: {cell!r} is not a number") from None
    if not math.isfinite(value):
        raise DataError(f"{src}, line {line_number}, {label}: {cell!r} is not finite")
    return value


def _rate_from_time(src, t, label, line_numbers):
    steps = np.diff(t)
    bad = np.flatnonzero(steps <= 0)
    if bad.size:
        k = bad[0]
        what = "goes backwards" if steps[k] < 0 else "repeats"
        raise DataError(f"{src}, line {line_numbers[k + 1]}, time {label}: time {what} "
                        f"({t[k + 1]:g} s after {t[k]:g} s on line {line_numbers[k]})")
    step = float(np.median(steps))
    off = np.flatnonzero(np.abs(steps - step) > STEP_RTOL * step)
    if off.size:
        k = off[0]
        raise DataError(f"{src}, line {line_numbers[k + 1]}, time {label}: irregular sampling: "
                        f"step {steps[k]:g} s differs from the median step {step:g} s by more "
                        f"than {STEP_RTOL:g} relative")
    return 1.0 / step


def _dbo_candidates():
    """Folders searched for the DBO data, in order."""
    candidates = []
    if os.environ.get(DBO_ENV_VAR):
        candidates.append(Path(os.environ[DBO_ENV_VAR]).expanduser())
    candidates.append(Path(__file__).resolve().parents[2].parent / "shared" / "data" / "dbo")
    candidates.append((Path.cwd() / ".." / "shared" / "data" / "dbo").resolve())
    return candidates


def default_dbo_dir():
    """Locate the DBO micromanipulator data folder.

    Looks in ``$PIEZODESIGN_DBO_DIR``, then ``<repo>/../shared/data/dbo``, then
    ``<cwd>/../shared/data/dbo``.

    Returns
    -------
    pathlib.Path or None
        The first folder holding ``Model_Vi_Do.dat``, or None.
    """
    return next((d for d in _dbo_candidates() if (d / _DBO_FILES["model"]).is_file()), None)


def dbo_split(record):
    """The DBO identification split: training and holdout parts of Model_Vi_Do.dat.

    Parameters
    ----------
    record : Measurement
        The ``"model"`` record of :func:`load_dbo`.

    Returns
    -------
    train, holdout : Measurement
        Rows :data:`DBO_TRAIN_ROWS` and rows from :data:`DBO_HOLDOUT_START` on.

    Raises
    ------
    DataError
        If the record is too short to hold both parts.
    """
    if len(record) <= DBO_HOLDOUT_START:
        raise DataError(f"{record.source}: {len(record)} rows, the DBO split needs more than "
                        f"{DBO_HOLDOUT_START} (is this Model_Vi_Do.dat?)")
    return record.slice(*DBO_TRAIN_ROWS), record.slice(DBO_HOLDOUT_START, len(record))


def load_dbo(folder=None):
    """Load the DBO measurements (input column 1, output column 5, 200 Hz).

    Parameters
    ----------
    folder : str or path-like, optional
        Data folder; found with :func:`default_dbo_dir` when omitted.

    Returns
    -------
    dict of str to Measurement
        ``"model"`` (Model_Vi_Do.dat) and ``"test"`` (Test_Vi_Do_Di.dat).

    Raises
    ------
    DataError
        If the folder or a file is not found, or a file is bad.
    """
    if folder is None:
        folder = default_dbo_dir()
        if folder is None:
            looked = ", ".join(str(d) for d in _dbo_candidates())
            raise DataError(f"DBO data not found: no {_DBO_FILES['model']} in any of: {looked}. "
                            f"Set {DBO_ENV_VAR} to the folder that holds it.")
    folder = Path(folder)
    return {key: load_measurement(folder / name, 1, 5, rate_Hz=DBO_RATE_HZ)
            for key, name in _DBO_FILES.items()}

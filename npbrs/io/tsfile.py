"""Labelled real recordings in the ``.ts`` format (UEA/UCR time series archive, as sktime ships them).

:func:`read_ts` parses an equal-length, multivariate, classified ``.ts`` file (the header's ``@classLabel``
names the classes; each data line holds one recording, its channels separated by ``:`` and the class last);
:func:`sktime_data_file` finds a data set file inside an installed sktime without importing sktime (nothing
is downloaded: BasicMotions ships inside the sktime wheel); :func:`concatenate_recordings` builds
segmentation problems from them: sequences of recordings of different classes, one after another, with the
class of every step as ``true_skill``. :func:`basicmotions` does both for sktime's BasicMotions (a smart
watch's 3-d accelerometer and 3-d gyroscope, 10 Hz, 10 s recordings of standing, running, walking and
badminton; 40 training and 40 test recordings).
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import numpy as np
import xarray as xr

from npbrs.errors import InputError
from npbrs.io import make_demonstrations

__all__ = ["read_ts", "sktime_data_file", "concatenate_recordings", "basicmotions"]


def read_ts(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Read an equal-length classified ``.ts`` file.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    X : float array (n, D, L)
        n recordings of D channels and L steps.
    y : int array (n,)
        The class of each recording, as an index into ``classes``.
    classes : list of str
        The class names in the order of the header's ``@classLabel true ...`` line.

    Raises
    ------
    InputError
        A missing file, a file without class labels, a missing value (``?``), recordings of unequal length
        or channel counts, or a class not named in the header (naming the line).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError as err:
        raise InputError(f"{path}: no such file") from err
    classes: list[str] | None = None
    rows, labels = [], []
    in_data = False
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        if not in_data:
            key, _, rest = line.partition(" ")
            key = key.lower()
            if key == "@classlabel":
                words = rest.split()
                if not words or words[0].lower() != "true" or len(words) < 2:
                    raise InputError(f"{path}:{number}: the data set has no class labels")
                classes = words[1:]
            elif key == "@data":
                in_data = True
            continue
        if classes is None:
            raise InputError(f"{path}: no '@classLabel true ...' line before @data")
        *channels, label = line.split(":")
        if label not in classes:
            raise InputError(f"{path}:{number}: class {label!r} is not one of {classes}")
        try:
            values = [np.array([float(v) for v in ch.split(",")]) for ch in channels]
        except ValueError as err:
            raise InputError(f"{path}:{number}: not a number ({err}); missing values are not supported") from err
        if len({v.size for v in values}) != 1 or not all(np.isfinite(v).all() for v in values):
            raise InputError(f"{path}:{number}: channels of unequal length or non-finite values")
        rows.append(np.stack(values))
        labels.append(classes.index(label))
    if not rows:
        raise InputError(f"{path}: no recordings after @data")
    if len({r.shape for r in rows}) != 1:
        raise InputError(f"{path}: recordings of different shapes {sorted({r.shape for r in rows})}")
    return np.stack(rows), np.asarray(labels, dtype=np.int64), list(classes)


def sktime_data_file(problem: str, split: str) -> Path:
    """``sktime/datasets/data/<problem>/<problem>_<split>.ts`` of the installed sktime, found with
    :func:`importlib.util.find_spec` (sktime itself is not imported; nothing is downloaded).

    Raises
    ------
    InputError
        sktime is not installed (``pip install 'npbrs[real]'``), or it has no such file.
    """
    spec = importlib.util.find_spec("sktime")
    if spec is None or not spec.submodule_search_locations:
        raise InputError(f"the {problem} data set ships with sktime, which is not installed: "
                         "pip install 'npbrs[real]' (sktime==1.3.0)")
    root = Path(list(spec.submodule_search_locations)[0])
    path = root / "datasets" / "data" / problem / f"{problem}_{split}.ts"
    if not path.is_file():
        raise InputError(f"{path}: the installed sktime has no {problem} {split} file")
    return path


def concatenate_recordings(X: np.ndarray, y: np.ndarray, classes: list[str], n_sequences: int,
                           per_sequence: int, seed: int = 0, name: str = "recordings") -> xr.Dataset:
    """Segmentation problems from classified recordings: each of ``n_sequences`` sequences is
    ``per_sequence`` recordings of distinct classes one after another.

    With ``rng = numpy.random.default_rng(seed)``, sequence i takes ``per_sequence`` distinct classes in a
    random order (``rng.permutation`` of the classes, first ``per_sequence``) and, for each, the next unused
    recording of that class in an order shuffled once per class (``rng.permutation``), so no recording is used
    twice. The state of a step is the recording's channels at that step (D = channels), its ``true_skill``
    the recording's class index.

    Parameters
    ----------
    X : float array (n, D, L); y : int array (n,); classes : list of str (from :func:`read_ts`)
    n_sequences, per_sequence : int >= 1, per_sequence <= len(classes)
    seed : int
    name : str
        The prefix of the sequence names.

    Returns
    -------
    xarray.Dataset
        A demonstrations Dataset (``state`` (N, per_sequence L, D), ``length``, ``true_skill``) with
        attributes ``domain="timeseries"``, ``sequence_names``, ``skill_names`` (the classes joined by ``,``)
        and ``recordings`` (each sequence's recording indices into X, ``;`` between sequences).

    Raises
    ------
    InputError
        ``per_sequence`` above the number of classes, or too few recordings of some class.
    """
    K = len(classes)
    if not 1 <= per_sequence <= K or n_sequences < 1:
        raise InputError(f"per_sequence must be in [1, {K}] (distinct classes) and n_sequences >= 1, got "
                         f"{per_sequence} and {n_sequences}")
    rng = np.random.default_rng(seed)
    pools = {k: list(rng.permutation(np.flatnonzero(y == k))) for k in range(K)}
    states, truths, used = [], [], []
    for i in range(n_sequences):
        order = rng.permutation(K)[:per_sequence]
        picks = []
        for k in order:
            if not pools[int(k)]:
                raise InputError(f"not enough recordings of class {classes[int(k)]!r} for {n_sequences} "
                                 f"sequences of {per_sequence}")
            picks.append(int(pools[int(k)].pop(0)))
        states.append(np.concatenate([X[j].T for j in picks], axis=0))
        truths.append(np.concatenate([np.full(X.shape[2], y[j], np.int64) for j in picks]))
        used.append(picks)
    attrs = {"domain": "timeseries", "sequence_names": ",".join(f"{name}{i}" for i in range(n_sequences)),
             "skill_names": ",".join(classes), "recordings": ";".join(",".join(map(str, u)) for u in used)}
    return make_demonstrations(state=states, true_skill=truths, attrs=attrs)


def basicmotions(split: str = "TRAIN", n_sequences: int = 8, per_sequence: int = 4, seed: int = 0,
                 standardise: bool | tuple = False) -> xr.Dataset:
    """sktime's BasicMotions recordings (``split`` TRAIN or TEST, 40 each, 10 of every activity) made into
    ``n_sequences`` sequences of ``per_sequence`` activities (:func:`concatenate_recordings`).

    ``standardise``: False keeps the channels as recorded (accelerations in g, angular rates in rad/s);
    True scales every channel to zero mean and unit variance over this split's recordings; a (mean, std)
    pair of (D,) arrays applies those instead (the training split's, for held-out data). The mean and std
    used are in the attributes ``channel_mean`` and ``channel_std``.
    """
    X, y, classes = read_ts(sktime_data_file("BasicMotions", split))
    if standardise is True:
        mean, std = X.mean(axis=(0, 2)), X.std(axis=(0, 2))
    elif standardise is False:
        mean, std = np.zeros(X.shape[1]), np.ones(X.shape[1])
    else:
        mean, std = (np.asarray(a, dtype=float) for a in standardise)
    X = (X - mean[None, :, None]) / std[None, :, None]
    ds = concatenate_recordings(X, y, classes, n_sequences, per_sequence, seed, name=f"basicmotions_{split.lower()}_")
    ds.attrs.update(source=f"sktime BasicMotions_{split}.ts", channel_mean=",".join(f"{m:.6g}" for m in mean),
                    channel_std=",".join(f"{s:.6g}" for s in std))
    return ds

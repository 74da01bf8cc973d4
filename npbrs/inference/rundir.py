"""The run directory: the one module that writes its files and reads them back.

A run is a directory::

    config.json        the resolved configuration (every option, defaults filled in)
    draws.nc           ArviZ DataTree: posterior (label-invariant quantities per sweep), sample_stats
                       (acceptance counts of every move), log_likelihood (per sequence, for LOO), observed_data
    z_draws.nc         thinned draws of z (chain, zdraw, trajectory, time) and of the emission parameters
    segmentation.nc    the chosen segmentation and its skills' parameters
    checkpoint.npz     everything needed to continue (no pickles); removed only by ``--overwrite``
    summary.json       headline figures (sweeps, wall_s, log_joint, best_log_joint, n_skills, ...); the
                       evaluation stage (npbrs.analysis.stage) adds hamming, reward_ratio, heldout, ...
    heldout.json       the held-out evaluation (npbrs.analysis.heldout), when there is one

Every file is written through a temporary file and a rename (:func:`_atomic`), so a killed process leaves
either the old file or the new one. :func:`to_datatree` is the one conversion of the draws into ArviZ.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from npbrs.errors import ConfigError, InputError
from npbrs.io import atomic_write

__all__ = [
    "Run", "checkpoint_path", "config_path", "create", "load_run", "read_config_json", "read_segmentation",
    "read_summary", "read_thinned_draws", "segmentation_dataset", "to_datatree", "write_checkpoint",
    "write_config", "write_config_json", "write_draws", "write_files", "write_heldout", "write_segmentation", "write_summary", "write_z_draws",
    "z_draws_dataset",
]

_OUTPUTS = ("checkpoint.npz", "summary.json", "draws.nc", "z_draws.nc", "segmentation.nc")


# --- writing --------------------------------------------------------------------------------------------
def _atomic(path: Path, fill):
    """Write ``path`` by ``fill(temporary path)`` through :func:`npbrs.io.atomic_write` (a temporary file in
    the run directory, fsynced, renamed over ``path``, the directory fsynced), never leaving half a file; an
    OSError becomes a one-line InputError naming ``path``."""
    try:
        atomic_write(path, lambda handle: fill(Path(handle.name)), temporary=_temporary(path))
    except OSError as exc:
        raise InputError(f"{path}: could not write ({exc.strerror or exc})") from None


def _write_bytes(path: Path, writer):
    """``writer(file handle)`` into ``path`` atomically."""
    try:
        atomic_write(path, writer, temporary=_temporary(path))
    except OSError as exc:
        raise InputError(f"{path}: could not write ({exc.strerror or exc})") from None


def _temporary(path: Path) -> Path:
    # one known temporary name per output, replaced by the next write (a killed write leaves only this one)
    return path.with_name(path.name + ".tmp")


def _write_json(path: Path, obj):
    _write_bytes(path, lambda fh: fh.write(json.dumps(obj, indent=2).encode()))


def create(out: Path, overwrite: bool) -> None:
    """Make the run directory ``out`` (ConfigError when it holds files and ``overwrite`` is not given) and
    remove the outputs of an earlier run in it."""
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise ConfigError(f"{out}: run directory exists and is not empty; use --overwrite or --resume")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the run directory ({exc.strerror})") from None
    for stale in _OUTPUTS:
        (out / stale).unlink(missing_ok=True)


#: the RunConfig fields that name files: ``config.json`` records them as absolute paths, so that the run is
#: read again (report, evaluate, resume, skills export, the table scripts) from any working directory
PATH_FIELDS = ("demos", "mdp", "holdout")


def write_config(out: Path, cfg) -> None:
    """``config.json``: every field of the RunConfig ``cfg``, the files of :data:`PATH_FIELDS` made absolute."""
    config = dataclasses.asdict(cfg)
    for name in PATH_FIELDS:
        if config.get(name):
            config[name] = str(Path(config[name]).resolve())
    _write_json(out / "config.json", config)


def write_config_json(out, config: dict) -> None:
    """``config.json`` from a dict as :func:`read_config_json` returns it (an edited copy, e.g. the paths of
    a run made elsewhere)."""
    _write_json(config_path(out), config)


def write_files(out, files: dict) -> None:
    """Files of a run made elsewhere (``{name: bytes}``, e.g. by a worker of the Ray grid) into ``out``."""
    for name, blob in files.items():
        _write_bytes(Path(out) / name, lambda fh, blob=blob: fh.write(blob))


def checkpoint_path(out) -> Path:
    return Path(out) / "checkpoint.npz"


def write_checkpoint(out: Path, arrays: dict) -> None:
    """``checkpoint.npz`` of named arrays (npbrs.inference.checkpoint packs them)."""
    _write_bytes(checkpoint_path(out), lambda fh: np.savez(fh, **arrays))


def write_summary(out, summary: dict) -> None:
    _write_json(Path(out) / "summary.json", summary)


def to_datatree(posterior: dict, sample_stats: dict, sequence_log_lik, lengths, emission: str) -> xr.DataTree:
    """The draws as an ArviZ DataTree: ``posterior`` and ``sample_stats`` (name: (chain, draw) arrays),
    ``log_likelihood`` of every ``sequence`` (chain, draw, trajectory) and ``observed_data`` ``length``
    (trajectory); attribute ``emission``."""
    import warnings

    import numpyro  # noqa: F401  (numpyro before arviz)
    import arviz as az

    with warnings.catch_warnings():
        # a run ended by its time limit may hold fewer draws than chains, which is no naming mistake
        warnings.filterwarnings("ignore", message="Found chain dimension to be longer than draw dimension")
        tree = az.from_dict(
            {"posterior": posterior, "sample_stats": sample_stats,
             "log_likelihood": {"sequence": sequence_log_lik}, "observed_data": {"length": np.asarray(lengths)}},
            dims={"sequence": ["trajectory"], "length": ["trajectory"]},
        )
    tree.attrs["emission"] = emission
    return tree


def _theta_vars(ds: xr.Dataset, names, arrays, leading: tuple) -> None:
    for name, arr in zip(names, arrays):
        ds[f"theta_{name}"] = (leading + tuple(f"{name}_dim{i}" for i in range(arr.ndim - len(leading))), arr)


def z_draws_dataset(z, mask, names, theta_draws, z_thin: int, time_offset: int) -> xr.Dataset:
    """``z_draws.nc``'s content: ``z`` (chain, zdraw, trajectory, time), ``mask`` and ``theta_<name>``
    (chain, thetadraw, ...) of the thinned draws."""
    zds = xr.Dataset({"z": (("chain", "zdraw", "trajectory", "time"), z), "mask": (("trajectory", "time"), mask)},
                     attrs={"z_thin": z_thin, "time_offset": time_offset})
    _theta_vars(zds, names, theta_draws, ("chain", "thetadraw"))
    return zds


def segmentation_dataset(z, mask, chain: int, zdraw: int, time_offset: int, names, theta) -> xr.Dataset:
    """``segmentation.nc``'s content: the chosen ``z`` (trajectory, time), ``mask`` and ``theta_<name>``
    (mode, ...) of draw ``zdraw`` of ``chain``."""
    seg = xr.Dataset(
        {"z": (("trajectory", "time"), z), "mask": (("trajectory", "time"), mask)},
        attrs={"chain": chain, "zdraw": zdraw, "time_offset": time_offset,
               "rule": "least-squares co-assignment (Dahl 2006) over the second half of the thinned draws"},
    )
    _theta_vars(seg, names, theta, ("mode",))
    return seg


def _write_netcdf(obj, path: Path, **kwargs):
    _atomic(path, lambda tmp: obj.to_netcdf(str(tmp), **kwargs))


def write_draws(out: Path, tree: xr.DataTree) -> None:
    _write_netcdf(tree, out / "draws.nc")


def write_z_draws(out: Path, zds: xr.Dataset) -> None:
    _write_netcdf(zds, out / "z_draws.nc", engine="h5netcdf")


def write_segmentation(out: Path, seg: xr.Dataset) -> None:
    _write_netcdf(seg, out / "segmentation.nc", engine="h5netcdf")


def write_heldout(run_dir, result: dict) -> None:
    """``heldout.json`` first, then the ``heldout`` field of ``summary.json`` (when the run has one)."""
    run_dir = Path(run_dir)
    _write_json(run_dir / "heldout.json", result)
    summary = read_summary(run_dir)
    if summary is not None:
        summary["heldout"] = result
        write_summary(run_dir, summary)


# --- reading --------------------------------------------------------------------------------------------
def config_path(run_dir) -> Path:
    return Path(run_dir) / "config.json"


def read_config_json(run_dir) -> dict:
    """``config.json`` as written (ConfigError when there is none, or it is not JSON); npbrs.inference.config
    makes a RunConfig of it."""
    out = Path(run_dir)
    try:
        return json.loads(config_path(out).read_text())
    except FileNotFoundError:
        raise ConfigError(f"{out}: not a run directory (no config.json)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{config_path(out)}: unreadable run configuration ({exc})") from None


def read_summary(run_dir) -> dict | None:
    """``summary.json``, or None when the run did not get as far as writing it."""
    path = Path(run_dir) / "summary.json"
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not JSON ({exc})") from None


def _load_nc(path: Path, variables=None) -> xr.Dataset:
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            if variables is not None:
                ds = ds[[v for v in variables if v in ds]]
            return ds.load()
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: unreadable ({exc})") from None


def read_segmentation(run_dir) -> xr.Dataset:
    """``segmentation.nc``: the chosen ``z``, ``mask`` and ``theta_<name>`` (mode, ...), attrs ``chain``,
    ``zdraw``, ``time_offset``."""
    return _load_nc(Path(run_dir) / "segmentation.nc")


def read_thinned_draws(run_dir) -> tuple[xr.Dataset, dict]:
    """(``z_draws.nc`` with the thinned parameter draws, {gamma, kappa: (chain, draw) arrays of
    ``draws.nc``}): what a held-out evaluation needs of a finished run."""
    run_dir = Path(run_dir)
    path = run_dir / "z_draws.nc"
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            zds = ds.load()
    except FileNotFoundError:
        raise InputError(f"{path}: missing; the run did not finish (no thinned draws to evaluate)") from None
    except OSError as exc:
        raise InputError(f"{path}: not a readable netCDF file ({exc})") from None
    try:
        tree = xr.open_datatree(run_dir / "draws.nc", engine="h5netcdf")
        post = {k: np.asarray(tree["posterior"][k].values) for k in ("gamma", "kappa")}
        tree.close()
    except (FileNotFoundError, OSError, KeyError) as exc:
        raise InputError(f"{run_dir / 'draws.nc'}: missing or unreadable ({exc})") from None
    return zds, post


@dataclass(frozen=True)
class Run:
    """A run directory, loaded (the module docstring lists its files).

    Attributes
    ----------
    path : Path
        The run directory.
    draws : xarray.DataTree
        ``draws.nc``: posterior (chain, draw) label-invariant quantities, sample_stats (move counts),
        log_likelihood (``sequence`` (chain, draw, trajectory)), observed_data (``length``).
    config : dict
        ``config.json``, the resolved options of the run.
    summary : dict
        ``summary.json``; empty when the run did not get as far as writing it (see ``notes``).
    z_draws : xarray.Dataset
        ``z (chain, zdraw, trajectory, time)`` and ``mask (trajectory, time)``, attrs ``z_thin`` and
        ``time_offset``; the thinned parameter draws are left on disk.
    segmentation : xarray.Dataset
        ``segmentation.nc``: the chosen ``z`` (trajectory, time), ``mask`` and ``theta_<name>`` (mode, ...).
    notes : tuple of str
        What was missing or odd when loading.
    """

    path: Path
    draws: xr.DataTree
    config: dict
    summary: dict
    z_draws: xr.Dataset
    segmentation: xr.Dataset
    notes: tuple = ()

    @property
    def name(self) -> str:
        """The run directory's name."""
        return self.path.name

    @property
    def emission(self) -> str:
        """The emission the run used (ar, irl, subgoal, single)."""
        return str(self.config.get("emission") or self.draws.attrs.get("emission", "?"))

    @property
    def num_chains(self) -> int:
        return int(self.draws.posterior.sizes["chain"])

    @property
    def num_draws(self) -> int:
        """Sweeps recorded per chain."""
        return int(self.draws.posterior.sizes["draw"])

    @property
    def time_offset(self) -> int:
        """The emission's first scored step of the dataset (the AR emission skips its regressors)."""
        return int(self.segmentation.attrs.get("time_offset", 0))

    def demonstrations(self) -> xr.Dataset | None:
        """The demonstrations the run segmented (``config['demos']``, loaded), or None if that file is gone."""
        demos = self.config.get("demos")
        if not demos or not Path(demos).is_file():
            return None
        with xr.open_dataset(demos) as ds:
            return ds.load()

    def truth(self, demos: xr.Dataset | None = None) -> np.ndarray | None:
        """The true skills (trajectory, time) on the emission's steps, or None when they are not known."""
        ds = self.demonstrations() if demos is None else demos
        if ds is None or "true_skill" not in ds:
            return None
        z = self.segmentation["z"]
        off = self.time_offset
        truth = np.asarray(ds["true_skill"].values)[:, off : off + z.sizes["time"]]
        if truth.shape != z.shape:
            return None
        return truth.astype(np.int64)


def load_run(path) -> Run:
    """Load the run directory ``path`` (InputError naming the missing file when it is not a complete run)."""
    path = Path(path)
    if not path.is_dir():
        raise InputError(f"{path}: no such run directory")
    required = ("config.json", "draws.nc", "z_draws.nc", "segmentation.nc")
    missing = [name for name in required if not (path / name).is_file()]
    if missing:
        raise InputError(f"{path}: not a finished run directory (missing {', '.join(missing)}); "
                         "run `npbrs run ... --out` into it, or `npbrs run --resume` an interrupted run")
    notes = []
    try:
        config = json.loads(config_path(path).read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path / 'config.json'}: not JSON ({exc})") from None
    summary = read_summary(path)
    if summary is None:
        summary = {}
        notes.append("summary.json is missing: the run stopped while writing its outputs")
    try:
        with xr.open_datatree(path / "draws.nc") as dt:
            draws = dt.load()
    except (OSError, ValueError) as exc:
        raise InputError(f"{path / 'draws.nc'}: unreadable ({exc})") from None
    if "posterior" not in draws.children:
        raise InputError(f"{path / 'draws.nc'}: no posterior group")
    z_draws = _load_nc(path / "z_draws.nc", ["z", "mask"])
    segmentation = read_segmentation(path)
    demos = config.get("demos")
    if demos and not Path(demos).is_file():
        notes.append(f"the demonstrations file {demos} is not found from here: no truth or domain names")
    return Run(path, draws, config, summary, z_draws, segmentation, tuple(notes))

"""``model.json`` with ``model.npz`` beside it: the exact closed loop of a network of any
size, each compensated agent type written once (docs/formats.md).

``model.json`` holds the time domain, ``types`` (name -> the compensated A, B, C, in the
order that ``agent_type`` indexes), the protocol, a time-varying law and a graph schedule
as the per-agent form does, and ``"arrays": "model.npz"``. ``model.npz`` holds the
per-agent data: ``agent_type`` (N,) int64, ``x0`` (N, n_max) padded with NaN past each
agent's own order, ``edges`` (E, 3) rows (j, i, a_ij), ``delays`` (N,), ``xhat0`` and
``chi0`` (N, n). Arrays are stored exactly (binary float64), so the pair re-simulates
the network to the bit. Both are made and read here with whole-array operations; the
per-agent form (``agents`` with every agent's matrices) is read too
(:meth:`~.network.NetworkModel.from_json`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..errors import ScenarioError

#: the file beside model.json that holds the per-agent arrays
ARRAYS_FILE = "model.npz"
_KEYS = ("agent_type", "x0", "edges", "delays", "xhat0", "chi0")


def array_form(model: Any) -> tuple[dict, dict[str, np.ndarray]]:
    """``(model.json's dict, model.npz's arrays)`` of a :class:`~.network.NetworkModel`;
    the JSON's schedule keys (``delay_variation``, ``graphs``, ``switch_period``) are
    the model's own."""
    names = list(model.type_models)
    types = np.asarray(model.types)
    present, inverse = np.unique(types, return_inverse=True)
    agent_type = np.array([names.index(t) for t in present.tolist()],
                          np.int64)[inverse.reshape(-1)]
    orders = np.array([model.type_models[t][0].shape[0] for t in names], np.int64)
    own = orders[agent_type]
    N, n_max = len(agent_type), int(orders.max())
    x0 = np.full((N, n_max), np.nan)
    flat = np.concatenate(model.x0) if N else np.zeros(0)
    rows = np.repeat(np.arange(N), own)
    cols = np.arange(len(flat)) - np.repeat(np.cumsum(own) - own, own)
    x0[rows, cols] = flat
    head = {"time": model.time,
            "types": {t: {"A": A.tolist(), "B": B.tolist(), "C": C.tolist()}
                      for t, (A, B, C) in model.type_models.items()},
            "protocol": {"A": model.A.tolist(), "B": model.B.tolist(),
                         "C": model.C.tolist(), "F": model.F.tolist(),
                         "K": model.K.tolist()},
            "arrays": ARRAYS_FILE, **model._schedule_json()}
    arrays = {"agent_type": agent_type, "x0": x0,
              "edges": np.asarray(model.edges, np.float64).reshape(-1, 3),
              "delays": np.asarray(model.delays, np.float64),
              "xhat0": np.asarray(model.xhat0, np.float64),
              "chi0": np.asarray(model.chi0, np.float64)}
    return head, arrays


def write(model: Any, json_fh, npz_fh) -> None:
    """model.json into the text file ``json_fh`` and model.npz into the binary file
    ``npz_fh`` (uncompressed: float data hardly compresses)."""
    head, arrays = array_form(model)
    json_fh.write(json.dumps(head) + "\n")
    np.savez(npz_fh, **arrays)


def load_arrays(d: Mapping[str, Any], arrays: Any) -> Mapping[str, np.ndarray]:
    """The per-agent arrays of an array-form model.json ``d``: ``arrays`` is a mapping of
    them (``numpy.load`` of model.npz), the path of model.npz, or the folder that holds
    it; each array checked for its shape."""
    if arrays is None:
        raise ScenarioError(f"model.json keeps its per-agent data in {d['arrays']}; pass "
                            f"arrays= (its path, its folder or numpy.load of it), or read "
                            f"both with NetworkModel.read(path)")
    if isinstance(arrays, (str, Path)):
        path = Path(arrays)
        path = path / str(d["arrays"]) if path.is_dir() else path
        try:
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: z[k] for k in z.files}
        except (OSError, ValueError, EOFError) as exc:
            raise ScenarioError(f"{path}: cannot be read as the model's arrays "
                                f"({str(exc).splitlines()[0]}); give the model.npz written "
                                f"beside model.json") from None
    missing = [k for k in _KEYS if k not in arrays]
    if missing:
        raise ScenarioError(f"{d['arrays']}: has no {', '.join(missing)}; give the "
                            f"model.npz written beside this model.json")
    out = {k: np.asarray(arrays[k]) for k in _KEYS}
    N = len(out["agent_type"])
    n = len(d["protocol"]["A"])
    shapes = {"agent_type": (N,), "delays": (N,), "xhat0": (N, n), "chi0": (N, n)}
    for k, shape in shapes.items():
        if out[k].shape != shape:
            raise ScenarioError(f"{d['arrays']}: {k} has shape {out[k].shape}, not "
                                f"{shape}; give the model.npz written beside this "
                                f"model.json")
    if out["x0"].ndim != 2 or len(out["x0"]) != N or out["edges"].ndim != 2 \
            or out["edges"].shape[1] != 3:
        raise ScenarioError(f"{d['arrays']}: x0 {out['x0'].shape} or edges "
                            f"{out['edges'].shape} is not (N, n_max) / (E, 3); give the "
                            f"model.npz written beside this model.json")
    return out


def per_agent(d: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> dict:
    """The per-agent fields of :class:`~.network.NetworkModel` (types, type_models, x0,
    edges, delays, xhat0, chi0) from an array-form model.json ``d`` and its arrays."""
    names = list(d["types"])
    type_models = {t: (np.array(m["A"], float), np.array(m["B"], float),
                       np.array(m["C"], float)) for t, m in d["types"].items()}
    k = arrays["agent_type"].astype(np.int64)
    if len(k) and (k.min() < 0 or k.max() >= len(names)):
        raise ScenarioError(f"{d['arrays']}: agent_type holds {int(k.max())}, but "
                            f"model.json has {len(names)} types; give the model.npz written "
                            f"beside this model.json")
    orders = np.array([type_models[t][0].shape[0] for t in names], np.int64)
    own = orders[k]
    x0 = arrays["x0"]
    keep = np.arange(x0.shape[1])[None, :] < own[:, None]
    flat = x0[keep]                     # row-major: agent by agent, each its own order
    return {"types": tuple(np.asarray(names, dtype=object)[k].tolist()),
            "type_models": type_models,
            "x0": tuple(np.split(flat, np.cumsum(own)[:-1])),
            "edges": arrays["edges"].astype(float).reshape(-1, 3),
            "delays": arrays["delays"].astype(float),
            "xhat0": arrays["xhat0"].astype(float), "chi0": arrays["chi0"].astype(float)}

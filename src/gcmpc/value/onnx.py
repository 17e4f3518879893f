"""A value checkpoint as an ONNX graph, for a controller that runs outside Python.

:func:`export_onnx` turns a checkpoint (:func:`gcmpc.value.read_checkpoint`) into a
self-contained ONNX model of V(o, g) with the normalisation inside, built directly
from the plain arrays (:mod:`gcmpc.value.arrays`) with the ``onnx`` package's helper
API (no torch). Install the optional dependencies with ``pip install
"gcmpc[onnx]"``.

The graph (opset 17, IR version 8: those of ONNX 1.12, so older runtimes load it):

- inputs ``obs`` (N, obs_dim) and ``goal`` (N, goal_dim), N dynamic (a net without
  a goal, goal_dim = 0, has ``obs`` only);
- ``x = Concat(obs, goal)``, then the input normalisation as explicit ops,
  ``z = (x - in_mean) / in_std`` (``Sub``, ``Div``; not folded into the first layer,
  so the graph shows the same maps as :mod:`gcmpc.value.network` and the stored
  statistics can be read back from it);
- per hidden layer ``Gemm(h, W, b, transB=1)`` and ``Relu``; the last layer a
  ``Gemm`` to (N, 1);
- ``V = y * out_std + out_mean`` (``Mul``, ``Add``), squeezed to the output
  ``value`` (N,), in cost units.

Every initialiser and the inputs are float32 (default) or float64. The terminal
value clip ``[0, c_max / (1 - gamma)]`` that :class:`gcmpc.value_mpc.ValueMPC`
applies is *not* in the graph (the controller also overrides V in fallen states);
it is stored as metadata, as ``value_clip``, where c_max is known (a ``c_max``
metadata field, or passed in: ``gcmpc export`` computes the Diablo's from the
checkpoint's cost weights). Neither is the support guard: the checkpoint's
``obs_support`` (the training observations' mean and std) and its run settings
(``run_controller``: ``support_z``, ``support_width``, the temperature, ...) are
copied into the metadata where it has them.

Metadata (:func:`onnx_metadata`) goes into the model's ``metadata_props`` (each
value a JSON text, so ``"flat"`` is stored with its quotes) and into a JSON sidecar
next to the model (``OUT.json``, the same fields decoded, plus the graph's inputs
and outputs).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import gcmpc
from gcmpc.config import atomic_write_bytes, atomic_write_text
from gcmpc.value.arrays import NetArrays, parse_arrays
from gcmpc.value.checkpoint import RUN_SETTINGS_KEY, SUPPORT_KEY, read_checkpoint

#: Format name and version stored in the metadata of an exported model.
ONNX_FORMAT = "gcmpc-value-onnx"
ONNX_FORMAT_VERSION = 1
#: Opset and IR version of the exported graph.
OPSET = 17
IR_VERSION = 8

#: Checkpoint metadata fields copied into the ONNX metadata, where present.
COPIED_FIELDS = (
    "robot",
    "task",
    "obs_layout",
    "goal_layout",
    "goal_ranges",
    "obs_dim",
    "goal_dim",
    "hidden",
    "horizon",
    "gamma",
    "model_dt",
    "control_period",
    "dr",
    "targets",
    "episodes_trained",
    "updates",
    "package_version",
    # what a controller outside gcmpc needs to run the value as gcmpc does: the
    # training data's mean and std per observation feature (for a support guard,
    # ``support_z``) and the value's run settings (``gcmpc value``)
    SUPPORT_KEY,
    RUN_SETTINGS_KEY,
)

INSTALL_HINT = 'pip install "gcmpc[onnx]"'


def require_onnx():
    """The ``onnx`` module, or an ImportError that says how to install it."""
    try:
        import onnx
    except ImportError as exc:
        raise ImportError(
            f"exporting to ONNX needs the onnx package; install it with {INSTALL_HINT}"
        ) from exc
    return onnx


def max_stage_cost(meta: Mapping[str, Any], c_max: float | None = None) -> float | None:
    """The largest stage cost c_max of the task the checkpoint was trained on:
    ``c_max`` if given, else a ``c_max`` metadata field, else None. (A task's cost
    weights are its own business: ``gcmpc export`` works the Diablo's out of
    ``train_config.controller.cost`` and passes them in.)"""
    if c_max is not None:
        return float(c_max)
    if meta.get("c_max") is not None:
        return float(meta["c_max"])
    return None


def value_clip(
    meta: Mapping[str, Any], c_max: float | None = None
) -> tuple[float, float] | None:
    """``(0, c_max / (1 - gamma))``, the range :class:`gcmpc.value_mpc.ValueMPC`
    clips V into (same guard ``1 - gamma >= 1e-3``), with the checkpoint's training
    gamma and :func:`max_stage_cost`; None where c_max or gamma is unknown."""
    c_max = max_stage_cost(meta, c_max)
    gamma = meta.get("gamma")
    if c_max is None or gamma is None:
        return None
    return (0.0, c_max / max(1.0 - float(gamma), 1e-3))


def onnx_metadata(
    meta: Mapping[str, Any],
    *,
    dtype: np.dtype,
    source: Path | None = None,
    c_max: float | None = None,
) -> dict[str, Any]:
    """The fields an exported model carries (JSON-serialisable values): format,
    dtype, the normalisation, the checkpoint's :data:`COPIED_FIELDS`, ``c_max`` and
    ``value_clip`` where known, and the source checkpoint's name and SHA-256."""
    out: dict[str, Any] = {
        "format": ONNX_FORMAT,
        "format_version": ONNX_FORMAT_VERSION,
        "exporter_version": gcmpc.__version__,
        "dtype": np.dtype(dtype).name,
        "normalisation": "in graph: z = (concat(obs, goal) - in_mean) / in_std, "
        "value = out_std * MLP(z) + out_mean",
    }
    for key in COPIED_FIELDS:
        if key in meta:
            out[key] = meta[key]
    c_max = max_stage_cost(meta, c_max)
    if c_max is not None:
        out["c_max"] = c_max
    clip = value_clip(meta, c_max)
    if clip is not None:
        out["value_clip"] = list(clip)
    if source is not None:
        out["source_checkpoint"] = source.name
        out["source_sha256"] = hashlib.sha256(source.read_bytes()).hexdigest()
    return out


def build_model(
    net: NetArrays,
    metadata: Mapping[str, Any] | None = None,
    *,
    dtype: str | np.dtype = np.float32,
):
    """The ONNX ``ModelProto`` of V(o, g) for the parsed arrays ``net`` (see the
    module docstring for the graph), with ``metadata`` as ``metadata_props``."""
    onnx = require_onnx()
    from onnx import TensorProto, helper, numpy_helper

    dtype = np.dtype(dtype)
    if dtype == np.float32:
        elem = TensorProto.FLOAT
    elif dtype == np.float64:
        elem = TensorProto.DOUBLE
    else:
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")

    inits = []

    def const(name: str, a: np.ndarray) -> str:
        inits.append(numpy_helper.from_array(np.asarray(a, dtype=dtype), name))
        return name

    nodes = []
    inputs = [helper.make_tensor_value_info("obs", elem, ["N", net.obs_dim])]
    if net.goal_dim:
        inputs.append(helper.make_tensor_value_info("goal", elem, ["N", net.goal_dim]))
        nodes.append(helper.make_node("Concat", ["obs", "goal"], ["x"], axis=1))
        x = "x"
    else:
        x = "obs"
    nodes.append(helper.make_node("Sub", [x, const("in_mean", net.in_mean)], ["xc"]))
    nodes.append(helper.make_node("Div", ["xc", const("in_std", net.in_std)], ["z"]))
    h = "z"
    last = len(net.weights) - 1
    for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        out = f"layer{i}" if i < last else "y"
        nodes.append(
            helper.make_node(
                "Gemm",
                [h, const(f"layer{i}.weight", w), const(f"layer{i}.bias", b)],
                [out],
                transB=1,
            )
        )
        h = out
        if i < last:
            nodes.append(helper.make_node("Relu", [h], [f"relu{i}"]))
            h = f"relu{i}"
    nodes.append(helper.make_node("Mul", ["y", const("out_std", net.out_std)], ["ys"]))
    nodes.append(
        helper.make_node("Add", ["ys", const("out_mean", net.out_mean)], ["v2"])
    )
    axes = numpy_helper.from_array(np.array([1], dtype=np.int64), "squeeze_axes")
    inits.append(axes)
    nodes.append(helper.make_node("Squeeze", ["v2", "squeeze_axes"], ["value"]))
    output = helper.make_tensor_value_info("value", elem, ["N"])
    graph = helper.make_graph(
        nodes,
        "gcmpc_value",
        inputs,
        [output],
        initializer=inits,
        doc_string="V(o, g) of a gcmpc value checkpoint, in cost units",
    )
    model = helper.make_model(
        graph,
        opset_imports=[helper.make_opsetid("", OPSET)],
        producer_name="gcmpc",
        producer_version=gcmpc.__version__,
        doc_string="goal-conditioned terminal value V(o, g); see metadata_props",
    )
    model.ir_version = IR_VERSION
    helper.set_model_props(
        model, {k: json.dumps(v) for k, v in (metadata or {}).items()}
    )
    onnx.checker.check_model(model)
    return model


def read_metadata(model) -> dict[str, Any]:
    """The metadata of an exported model (a ModelProto or a path), decoded."""
    if not hasattr(model, "metadata_props"):
        model = require_onnx().load(str(model))
    return {p.key: json.loads(p.value) for p in model.metadata_props}


def sidecar_path(out: str | os.PathLike) -> Path:
    """``OUT.json`` for ``OUT.onnx``: the JSON file written next to the model."""
    return Path(out).with_suffix(".json")


def export_onnx(
    checkpoint: str | os.PathLike,
    out: str | os.PathLike,
    *,
    dtype: str | np.dtype = np.float32,
    c_max: float | None = None,
) -> dict[str, Any]:
    """Write the checkpoint's V(o, g) as ONNX to ``out`` and its sidecar
    :func:`sidecar_path` (both atomically).

    ``c_max``: the task's largest stage cost, for the ``value_clip`` metadata, if the
    checkpoint's metadata has no ``c_max`` field (see :func:`max_stage_cost`).

    Returns:
        The sidecar's contents: ``onnx`` and ``json`` (the paths written), ``inputs``
        and ``outputs`` (name -> shape, ``"N"`` the batch), ``metadata`` (the fields
        also stored in ``metadata_props``).

    Raises:
        FileNotFoundError: no checkpoint at ``checkpoint``.
        ValueError: not a gcmpc value checkpoint, or a bad ``dtype``.
        ImportError: onnx is not installed.
    """
    require_onnx()
    checkpoint = Path(checkpoint)
    out = Path(out)
    if out.suffix == ".json":
        raise ValueError(f"{out} would be overwritten by the JSON sidecar; use .onnx")
    arrays, meta = read_checkpoint(checkpoint)
    net = parse_arrays(arrays)
    dtype = np.dtype(dtype)
    md = onnx_metadata(meta, dtype=dtype, source=checkpoint, c_max=c_max)
    model = build_model(net, md, dtype=dtype)
    inputs = {"obs": ["N", net.obs_dim]}
    if net.goal_dim:
        inputs["goal"] = ["N", net.goal_dim]
    side = sidecar_path(out)
    info = {
        "onnx": str(out),
        "json": str(side),
        "opset": OPSET,
        "ir_version": IR_VERSION,
        "inputs": inputs,
        "outputs": {"value": ["N"]},
        "metadata": md,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out, model.SerializeToString())
    atomic_write_text(side, json.dumps(info, indent=2) + "\n")
    return info

"""Tiny ONNX VAE pairs that speak the protocol of ``curation.filters.vae`` (docs/vae-onnx.md).

Test fixtures, not models: the encoder averages the surface points into a sphere
(centre = mean xyz, radius = mean distance to it) and the decoder returns the analytic
SDF of that sphere, ``|q - c| - r``. ``kind="lattice"`` decodes a lattice of small balls
instead (a fragmented reconstruction), ``kind="sphere_tsdf"`` the sphere's SDF clipped to
+-0.01 (truncated, like the project's VAE); ``posterior=True`` adds ``mean`` and ``logvar``
outputs to the encoder for the ``sample_latent`` path.
"""

import numpy as np
import onnx
from onnx import TensorProto, helper

OPSET = 17


def _const(name, values, dtype=np.int64):
    return helper.make_node("Constant", [], [name], value=onnx.numpy_helper.from_array(np.asarray(values, dtype)))


def _encoder(posterior: bool) -> onnx.ModelProto:
    nodes = [
        _const("s0", [0]), _const("s3", [3]), _const("ax2", [2]),
        helper.make_node("Slice", ["surface", "s0", "s3", "ax2"], ["xyz"]),
        helper.make_node("ReduceMean", ["xyz"], ["c"], axes=[1], keepdims=1),
        helper.make_node("Sub", ["xyz", "c"], ["d"]),
        helper.make_node("Mul", ["d", "d"], ["d2"]),
        helper.make_node("ReduceSum", ["d2", "ax2"], ["n2"], keepdims=1),
        helper.make_node("Sqrt", ["n2"], ["n"]),
        helper.make_node("ReduceMean", ["n"], ["r"], axes=[1], keepdims=1),
        helper.make_node("Concat", ["c", "r"], ["latents"], axis=2),
    ]
    outputs = [helper.make_tensor_value_info("latents", TensorProto.FLOAT, ["B", 1, 4])]
    if posterior:
        nodes += [helper.make_node("Identity", ["latents"], ["mean"]),
                  _const("lv", np.full((1, 1, 4), np.log(0.05 ** 2)), np.float32),
                  helper.make_node("Mul", ["latents", "zero"], ["z"]),
                  helper.make_node("Add", ["z", "lv"], ["logvar"]),
                  _const("zero", [0.0], np.float32)]
        nodes.insert(0, nodes.pop())                                   # the constant first (topological order)
        outputs += [helper.make_tensor_value_info(n, TensorProto.FLOAT, ["B", 1, 4]) for n in ("mean", "logvar")]
    graph = helper.make_graph(nodes, "sphere_encoder",
                              [helper.make_tensor_value_info("surface", TensorProto.FLOAT, ["B", "N", 7])], outputs)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])


def _decoder(kind: str) -> onnx.ModelProto:
    nodes = [_const("ax2", [2])]
    if kind in ("sphere", "sphere_tsdf"):
        nodes += [_const("s0", [0]), _const("s3", [3]), _const("s4", [4]), helper.make_node("Slice", ["latents", "s0", "s3", "ax2"], ["c"]),
                  helper.make_node("Slice", ["latents", "s3", "s4", "ax2"], ["r"]),
                  helper.make_node("Sub", ["queries", "c"], ["d"])]
    else:  # lattice of balls of radius 0.1, spacing 1/3: fragments everywhere
        nodes += [_const("k", [3.0], np.float32), _const("half", [0.5], np.float32),
                  _const("rr", [0.1], np.float32),
                  helper.make_node("Mul", ["queries", "k"], ["p"]),
                  helper.make_node("Floor", ["p"], ["fl"]),
                  helper.make_node("Sub", ["p", "fl"], ["fr"]),
                  helper.make_node("Sub", ["fr", "half"], ["dk"]),
                  helper.make_node("Div", ["dk", "k"], ["d"]),
                  helper.make_node("Identity", ["rr"], ["r"])]
    nodes += [helper.make_node("Mul", ["d", "d"], ["d2"]),
              helper.make_node("ReduceSum", ["d2", "ax2"], ["n2"], keepdims=1),
              helper.make_node("Sqrt", ["n2"], ["n"]),
              helper.make_node("Sub", ["n", "r"], ["s0d"])]
    if kind == "sphere_tsdf":                                          # truncated like the project's VAE
        nodes += [_const("lo", -0.01, np.float32), _const("hi", 0.01, np.float32),
                  helper.make_node("Clip", ["s0d", "lo", "hi"], ["s"])]
    else:
        nodes += [helper.make_node("Identity", ["s0d"], ["s"])]
    nodes += [helper.make_node("Squeeze", ["s", "ax2"], ["sdf"])]
    graph = helper.make_graph(nodes, f"{kind}_decoder",
                              [helper.make_tensor_value_info("latents", TensorProto.FLOAT, ["B", 1, 4]),
                               helper.make_tensor_value_info("queries", TensorProto.FLOAT, ["B", "M", 3])],
                              [helper.make_tensor_value_info("sdf", TensorProto.FLOAT, ["B", "M"])])
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)])


def write_pair(folder, kind: str = "sphere", posterior: bool = False) -> tuple[str, str]:
    """Write ``vae_encoder.onnx`` and ``vae_decoder.onnx`` into ``folder``; returns their paths."""
    enc, dec = _encoder(posterior), _decoder(kind)
    onnx.checker.check_model(enc)
    onnx.checker.check_model(dec)
    paths = (str(folder / "vae_encoder.onnx"), str(folder / "vae_decoder.onnx"))
    onnx.save(enc, paths[0])
    onnx.save(dec, paths[1])
    return paths

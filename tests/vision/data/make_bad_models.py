"""Build the small bad-model fixtures (committed; CI has no onnx package)."""
import json
import onnx
from onnx import TensorProto, helper

def model(in_ch, out_ch, meta):
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, ["n", in_ch, "h", "w"])
    y = helper.make_tensor_value_info("maps", TensorProto.FLOAT, ["n", out_ch, "h2", "w2"])
    w = helper.make_tensor("w", TensorProto.FLOAT, [out_ch, in_ch, 2, 2], [0.1] * (out_ch * in_ch * 4))
    node = helper.make_node("Conv", ["image", "w"], ["maps"], strides=[2, 2])
    g = helper.make_graph([node], "g", [x], [y], [w])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    if meta is not None:
        p = m.metadata_props.add(); p.key = "teapluck"; p.value = json.dumps(meta)
    onnx.checker.check_model(m)
    return m

ok = {"format": "teapluck-shoot-instances", "version": 1, "scale": 0.5}
onnx.save(model(3, 2, None), "tests/vision/data/no_meta.onnx")
onnx.save(model(3, 2, dict(ok, version=99)), "tests/vision/data/version99.onnx")
onnx.save(model(1, 2, ok), "tests/vision/data/grey_input.onnx")
onnx.save(model(3, 2, ok), "tests/vision/data/tiny_valid.onnx")
onnx.save(model(3, 2, dict(ok, colour="sepia")), "tests/vision/data/bad_colour.onnx")

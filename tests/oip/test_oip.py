"""The Open Inference Protocol against a real `expectd serve`, with Triton's own Python clients
(tritonclient[http,grpc], unchanged): health and metadata, sequences over REST with binary
tensors on and off, gRPC streaming of two interleaved sequences, a trace model and the hand pair
over both, and bad requests. Every reply
is compared, to the bit, with the native API's reply for the same frames on another stream.

Run by .ci/run: EXPECTD_BIN=target/debug/expectd python -m pytest tests/oip
"""

import json
import os
import pathlib
import queue
import socket
import subprocess
import time
import urllib.error
import urllib.request

import numpy as np
import pytest
import tritonclient.grpc as grpcclient
import tritonclient.http as httpclient
from tritonclient.utils import InferenceServerException

BINARY = os.environ.get("EXPECTD_BIN", "target/debug/expectd")
EXAMPLES = pathlib.Path(__file__).resolve().parents[2] / "examples" / "frames"
WAIT_SECONDS = 30


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self):
        self.http_port, self.grpc_port = free_port(), free_port()
        self.process = subprocess.Popen(
            [BINARY, "serve", "--addr", f"127.0.0.1:{self.http_port}", "--grpc-addr", f"127.0.0.1:{self.grpc_port}"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + WAIT_SECONDS
        while time.monotonic() < deadline:
            try:
                if self.get("/healthz")[0] == 200:
                    return
            except OSError:
                time.sleep(0.05)
        self.stop()
        raise RuntimeError("expectd did not come up")

    def stop(self):
        self.process.terminate()
        try:
            self.process.wait(timeout=WAIT_SECONDS)
        except subprocess.TimeoutExpired:
            self.process.kill()

    def request(self, method, path, body=None, content_type=None):
        request = urllib.request.Request(f"http://127.0.0.1:{self.http_port}{path}", data=body, method=method)
        if content_type:
            request.add_header("content-type", content_type)
        try:
            with urllib.request.urlopen(request, timeout=WAIT_SECONDS) as reply:
                return reply.status, json.loads(reply.read() or b"null")
        except urllib.error.HTTPError as e:
            return e.code, json.loads(e.read() or b"null")

    def get(self, path):
        return self.request("GET", path)

    def native(self, stream, model, frame, seq=None):
        """One frame on the native octet-stream route; its JSON reply."""
        query = f"model={model}" + (f"&seq={seq}" if seq is not None else "")
        status, reply = self.request(
            "POST", f"/v1/streams/{stream}/frames?{query}", frame.astype("<f4").tobytes(), "application/octet-stream"
        )
        assert status == 200, reply
        return reply


@pytest.fixture(scope="module")
def server():
    s = Server()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def models(server):
    status, listing = server.get("/v1/models")
    assert status == 200
    return {m["name"]: m for m in listing["models"]}


def frames(model, count, seed):
    rows, cols = model["input"]["rows"], model["input"]["cols"]
    low, high = model["input"]["range"]
    rng = np.random.default_rng(seed)
    return [rng.uniform(low, high, (rows, cols)).astype(np.float32) for _ in range(count)]


def native_outputs(model, reply):
    """The native reply's members as the protocol's named outputs (see src/server/oip/outputs.rs)."""
    out = reply["output"]
    named = {}

    def task(prefix, output, readout):
        if "probabilities" in output and "class" in output:
            named[prefix + "output"] = output["probabilities"]
            named[prefix + "class"] = [output["class"]]
        elif "fault" in output:
            named[prefix + "output"] = output["probabilities"]
            types = readout.get("fault_types", [])
            named["fault_type"] = [types.index(output["fault_type"]) if output["fault_type"] else -1]
        elif "fit_errors" in output:
            named[prefix + "output"] = [output[axis] for axis in readout["axes"]]
            named[prefix + "fit_errors"] = output["fit_errors"]
            named[prefix + "units"] = output["units"]
        if output.get("track"):
            t = output["track"]
            named[prefix + "track"] = [t["x"], t["y"], t["radius"]]

    task("", out, model["output"])
    if "partner" in out:
        task("partner_", out["partner"], model["output"])
    for name in ("expectation", "difference"):
        if reply[name] is not None:
            named[name] = reply[name]
    named["fault_score"] = [reply["fault_score"]]
    return named


def assert_same(got, want, context):
    """Every output equal to the native one, to the bit."""
    assert sorted(got) == sorted(want), context
    for name, values in want.items():
        dtype = np.int64 if name in ("class", "fault_type") else np.float32
        expected = np.asarray(values, dtype=dtype).ravel()
        actual = np.asarray(got[name]).ravel()
        assert actual.dtype == dtype, (context, name, actual.dtype)
        assert np.array_equal(actual.view(np.uint8), expected.view(np.uint8)), (context, name, actual, expected)


def test_health_and_every_models_metadata(server, models):
    client = httpclient.InferenceServerClient(f"127.0.0.1:{server.http_port}")
    assert client.is_server_live() and client.is_server_ready()
    meta = client.get_server_metadata()
    assert meta["name"] == "expectd" and {"binary_tensor_data", "sequence"} <= set(meta["extensions"])
    grpc = grpcclient.InferenceServerClient(f"127.0.0.1:{server.grpc_port}")
    assert grpc.is_server_live() and grpc.is_server_ready()
    assert set(models) == {"cross", "hand", "hands", "lane", "wafer"}
    for name, model in models.items():
        shape = [model["input"]["rows"], model["input"]["cols"]]
        for metadata in (client.get_model_metadata(name), grpc.get_model_metadata(name, as_json=True)):
            assert metadata["name"] == name and metadata["versions"] == [model["version"]]
            (frame,) = metadata["inputs"]
            assert (frame["name"], frame["datatype"], [int(d) for d in frame["shape"]]) == ("frame", "FP32", shape)
            outputs = {o["name"]: o for o in metadata["outputs"]}
            assert {"output", "expectation", "difference", "fault_score"} <= set(outputs), name
            assert [int(d) for d in outputs["expectation"]["shape"]] == shape
            assert ("track" in outputs) == (name in ("hand", "hands")), name
        assert client.is_model_ready(name) and grpc.is_model_ready(name)
    assert not client.is_model_ready("nope") and not grpc.is_model_ready("nope")


def rest_infer(client, model, frame, binary, sequence_id=0, start=False, end=False, names=None):
    frame_input = httpclient.InferInput("frame", list(frame.shape), "FP32")
    frame_input.set_data_from_numpy(frame, binary_data=binary)
    outputs = [httpclient.InferRequestedOutput(n, binary_data=binary) for n in names] if names else None
    return client.infer(model, [frame_input], outputs=outputs, sequence_id=sequence_id, sequence_start=start, sequence_end=end)


def result_outputs(result):
    return {o["name"]: result.as_numpy(o["name"]) for o in result.get_response()["outputs"]}


@pytest.mark.parametrize("binary", [True, False])
def test_rest_sequences_equal_the_native_replies(server, models, binary):
    client = httpclient.InferenceServerClient(f"127.0.0.1:{server.http_port}")
    lane = models["lane"]
    names = [o["name"] for o in client.get_model_metadata("lane")["outputs"]]
    stream, twin = f"v2-lane-{binary}", f"native-lane-{binary}"
    seq = frames(lane, 21, seed=1 if binary else 2)
    for i, frame in enumerate(seq[:20]):
        result = rest_infer(client, "lane", frame, binary, sequence_id=stream, start=i == 0, names=names)
        params = result.get_response()["parameters"]
        assert (params["stream"], params["seq"], params["gap"]) == (stream, i, False)
        want = native_outputs(lane, server.native(twin, "lane", frame))
        assert_same(result_outputs(result), want, (binary, i))
    # Without `outputs`, the client asks for every output as binary data: the same values.
    again = rest_infer(client, "lane", seq[20], binary, sequence_id=stream)
    assert_same(result_outputs(again), native_outputs(lane, server.native(twin, "lane", seq[20])), "all outputs")
    # The stream is the native one: visible, and continued over the native route.
    status, summary = server.get(f"/v1/streams/{stream}")
    assert status == 200 and (summary["model"], summary["frames_seen"], summary["last_seq"]) == ("lane", 21, 20)
    more = frames(lane, 1, seed=9)[0]
    assert server.native(stream, "lane", more) == {**server.native(twin, "lane", more), "stream": stream}
    # sequence_start on an existing stream starts it fresh; sequence_end removes it after the reply.
    restarted = rest_infer(client, "lane", seq[0], binary, sequence_id=stream, start=True, end=True)
    assert restarted.get_response()["parameters"]["seq"] == 0 and restarted.as_numpy("expectation") is None
    assert server.get(f"/v1/streams/{stream}")[0] == 404


def test_a_request_without_a_sequence_is_stepped_alone(server, models):
    client = httpclient.InferenceServerClient(f"127.0.0.1:{server.http_port}")
    frame = frames(models["cross"], 1, seed=3)[0]
    before = server.get("/readyz")[1]["streams"]
    first, second = (result_outputs(rest_infer(client, "cross", frame, True)) for _ in range(2))
    assert_same(first, native_outputs(models["cross"], server.native("alone-twin", "cross", frame)), "stateless")
    assert_same(second, {k: v.tolist() for k, v in first.items()}, "no state kept")
    assert "expectation" not in first
    assert server.get("/readyz")[1]["streams"] == before + 1, "only the native twin was created"


def test_grpc_streaming_of_two_interleaved_sequences(server, models):
    lane = models["lane"]
    client = grpcclient.InferenceServerClient(f"127.0.0.1:{server.grpc_port}")
    replies = queue.Queue()
    client.start_stream(callback=lambda result, error: replies.put((result, error)))
    sent = []
    seqs = {"g-a": frames(lane, 50, seed=4), "g-b": frames(lane, 50, seed=5)}
    try:
        for i in range(50):
            for stream, seq in seqs.items():
                frame_input = grpcclient.InferInput("frame", list(seq[i].shape), "FP32")
                frame_input.set_data_from_numpy(seq[i])
                client.async_stream_infer("lane", [frame_input], sequence_id=stream, sequence_start=i == 0)
                sent.append((stream, i))
        received = [replies.get(timeout=WAIT_SECONDS) for _ in sent]
    finally:
        client.stop_stream()
    for (stream, i), (result, error) in zip(sent, received):
        assert error is None, error
        params = result.get_response().parameters
        assert (params["stream"].string_param, params["seq"].uint64_param) == (stream, i), "replies in order"
        want = native_outputs(lane, server.native(f"native-{stream}", "lane", seqs[stream][i]))
        got = {o.name: result.as_numpy(o.name) for o in result.get_response().outputs}
        assert_same(got, want, (stream, i))
    # Unary ModelInfer continues the same stream.
    frame = frames(lane, 1, seed=6)[0]
    frame_input = grpcclient.InferInput("frame", list(frame.shape), "FP32")
    frame_input.set_data_from_numpy(frame)
    result = client.infer("lane", [frame_input], sequence_id="g-a")
    got = {o.name: result.as_numpy(o.name) for o in result.get_response().outputs}
    assert_same(got, native_outputs(lane, server.native("native-g-a", "lane", frame)), "unary")


def example_frames(name, model):
    """The generated sample frames of examples/frames/ (real wafer traces, people's hands)."""
    shape = (model["input"]["rows"], model["input"]["cols"])
    lines = (EXAMPLES / name).read_text().splitlines()
    return [np.asarray(json.loads(line)["frame"], dtype=np.float32).reshape(shape) for line in lines]


@pytest.mark.parametrize("name,examples", [("wafer", "wafer.jsonl"), ("hands", "people.jsonl")])
def test_a_trace_model_and_the_hand_pair_equal_the_native_replies(server, models, name, examples):
    """The outputs only these models have (a fault type; both hands' tracks) over REST and gRPC."""
    model = models[name]
    http = httpclient.InferenceServerClient(f"127.0.0.1:{server.http_port}")
    grpc = grpcclient.InferenceServerClient(f"127.0.0.1:{server.grpc_port}")
    seq = example_frames(examples, model)
    for i, frame in enumerate(seq):
        # Alternate transports on one sequence: it is one native stream either way.
        if i % 2 == 0:
            got = result_outputs(rest_infer(http, name, frame, True, sequence_id=f"v2-{name}", start=i == 0))
        else:
            frame_input = grpcclient.InferInput("frame", list(frame.shape), "FP32")
            frame_input.set_data_from_numpy(frame)
            result = grpc.infer(name, [frame_input], sequence_id=f"v2-{name}")
            got = {o.name: result.as_numpy(o.name) for o in result.get_response().outputs}
        want = native_outputs(model, server.native(f"native-{name}", name, frame))
        assert_same(got, want, (name, i))
        expected = {"wafer": {"fault_type"}, "hands": {"track", "partner_output", "partner_track"}}[name]
        assert expected <= set(got), (name, i, sorted(got))
    if name == "wafer":
        assert got["fault_type"][0] >= 0, "the examples end with a faulty wafer"


def test_bad_requests_raise_the_servers_message_and_leave_the_stream(server, models):
    lane = models["lane"]
    http = httpclient.InferenceServerClient(f"127.0.0.1:{server.http_port}")
    grpc = grpcclient.InferenceServerClient(f"127.0.0.1:{server.grpc_port}")
    frame = frames(lane, 1, seed=7)[0]
    rest_infer(http, "lane", frame, True, sequence_id="bad-ones", start=True)
    before = server.get("/v1/streams/bad-ones")[1]

    def bad(transport, model, data, datatype):
        module = httpclient if transport is http else grpcclient
        frame_input = module.InferInput("frame", list(data.shape), datatype)
        frame_input.set_data_from_numpy(data)
        with pytest.raises(InferenceServerException) as raised:
            transport.infer(model, [frame_input], sequence_id="bad-ones")
        return raised.value.message()

    for transport in (http, grpc):
        message = bad(transport, "lane", frame[:, :31].copy(), "FP32")
        assert "shape [30, 31]" in message and "[30, 32]" in message, message
        message = bad(transport, "lane", frame.astype(np.float16), "FP16")
        assert "FP16" in message and "send FP32" in message, message
        message = bad(transport, "nope", frame, "FP32")
        assert "unknown model" in message and "nope" in message, message
    assert server.get("/v1/streams/bad-ones")[1] == before, "the stream is unchanged"
    # The HTTP status codes are the native API's.
    status, body = server.request(
        "POST", "/v2/models/lane/infer", json.dumps({"inputs": [{"name": "frame", "shape": [1], "datatype": "FP32", "data": [0]}]}).encode()
    )
    assert status == 400 and isinstance(body["error"], str) and "shape" in body["error"]
    assert server.request("POST", "/v2/models/nope/infer", b"{}")[0] == 404

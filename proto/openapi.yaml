openapi: 3.0.3
info:
  title: expectd
  version: "1"
  description: |
    Filters live data streams with learned expectations. Each stream is bound to the model of
    its first frame and is processed strictly in order; `expectation` in a reply is the
    prediction made at the previous frame. Errors are `{"error":{"code":..,"message":..}}` with
    a stable `code`. The WebSocket messages are described in `schemas/*.schema.json`.
    Numbers in replies are f32 values written as the shortest decimal that reads back to the
    same f32; JSON frames are read as JSON numbers and rounded to f32.

    Input ranges: each model expects its frame's values in its `input.range` (`GET /v1/models`).
    The built-in models: `cross` [0, 1] (10×10 picture), `hand` and `hands` [0, 1] (48×48
    difference image), `lane` [-1, 1] (30×32 grey road picture; image bodies are scaled to it),
    `wafer` [-0.0565, 1.789] (140 sensor values: the range of its training traces). Values
    outside the range are stepped as they are; a frame whose step is not all finite numbers
    (values far outside the range overflow the network) is refused with `422 not_finite_result`
    and the stream is left as it was, so no reply holds a value that is not a number and
    `fault_score` is always in [0, 1].

    Access (see the README's "Running it safely"): with `--auth-tokens`, every route but
    `/healthz` and `/readyz` needs `Authorization: Bearer TOKEN` (a WebSocket upgrade may
    instead offer the subprotocol `bearer.TOKEN` beside `expectd`, or `?access_token=TOKEN`).
    Scopes: `read` for the GET routes, `write` for frames (POST and the WebSocket), `admin` for
    DELETE, `metrics` for `/metrics`. A missing or unknown token is `401 unauthorized` (with
    `WWW-Authenticate: Bearer`), a missing scope `403 forbidden`; a stream outside the token's
    prefix is `404 stream_not_found`, the same reply as a stream that does not exist. With or
    without tokens, a request whose `Origin` is neither the server's own nor in
    `--allowed-origins` is `403 origin_not_allowed`, and one whose `Host` is not served is
    `403 host_not_allowed`.

    The Open Inference Protocol (the KServe "v2" protocol of Triton and KServe clients) is
    served beside it under `/v2` (see those routes), and as gRPC on `--grpc-addr`
    (`proto/grpc_service.proto`): its `sequence_id` is a native stream.

    Limits every route shares: past `--max-connections` a new connection gets
    `503 too_many_connections` (plain HTTP) with `Retry-After`; a request line over 64 KiB is
    `414 uri_too_long`, oversized headers `431 headers_too_large`, a malformed request
    `400 bad_request`, each with the JSON error body. A client slower than `--header-timeout`
    (headers) or `--idle-timeout` (between requests, or not reading a reply) is disconnected.
servers:
  - url: http://127.0.0.1:8080
paths:
  /v1/streams/{stream}/frames:
    post:
      summary: One frame for one stream.
      parameters:
        - $ref: "#/components/parameters/stream"
        - name: model
          in: query
          description: Model name (binary and image bodies; a JSON body's `model` wins). Optional once the stream exists.
          schema: { type: string }
        - name: seq
          in: query
          description: >-
            Sequence number (binary and image bodies). Must grow; the last seq with the same frame
            again replays the last reply (`"replayed": true`), with another frame it is `409
            seq_reused`; an older seq is `409 stale_seq`. With --state redis:// the same holds
            across replicas, and a stream stepped with other weights of its model is `409
            model_mismatch`.
          schema: { type: integer, format: int64, minimum: 0 }
        - $ref: "#/components/parameters/fields"
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: "#/components/schemas/FrameRequest" }
          application/octet-stream:
            schema: { type: string, format: binary, description: "Little-endian f32, exactly the model's input length." }
          image/png:
            schema: { type: string, format: binary, description: "Made grey, resized to the model's input shape, scaled to its range." }
          image/jpeg:
            schema: { type: string, format: binary }
      responses:
        "200":
          description: The step's result.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/FrameReply" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "403": { $ref: "#/components/responses/Forbidden" }
        "404": { $ref: "#/components/responses/Error" }
        "408": { description: "The body did not arrive within --body-timeout (body_timeout).", content: { application/json: { schema: { $ref: "#/components/schemas/Error" } } } }
        "409": { $ref: "#/components/responses/Error" }
        "413": { $ref: "#/components/responses/Error" }
        "414": { $ref: "#/components/responses/Error" }
        "415": { $ref: "#/components/responses/Error" }
        "422":
          description: >-
            not_finite_result: the frame is finite, but its step is not (values far outside the
            model's input range overflow its network). The stream is left as it was.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Error" }
        "429": { $ref: "#/components/responses/RateLimited" }
        "503": { $ref: "#/components/responses/Overloaded" }
  /v1/streams/{stream}/ws:
    get:
      summary: WebSocket for one stream.
      description: |
        Each text message is a FrameRequest, each binary message a raw little-endian f32 frame
        (model from `?model=`). One reply per frame, in order, each a FrameReply or an Error
        message (`overloaded` when the step queue is full, `rate_limited` past `--rate-limit`);
        the socket stays open after an error unless the client breaks the protocol. The server
        selects the subprotocol `expectd` when offered. It closes the socket with 1009 and a
        reason when a message is larger than `--max-body`, with 1000 after `--ws-idle-timeout`
        seconds without a message (pings count), and with 1001 on shutdown.
      parameters:
        - $ref: "#/components/parameters/stream"
        - name: model
          in: query
          schema: { type: string }
        - $ref: "#/components/parameters/fields"
        - name: access_token
          in: query
          description: The bearer token, for clients that cannot set headers on an upgrade. Never logged.
          schema: { type: string }
      responses:
        "101": { description: Switching to the WebSocket protocol. }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "403": { $ref: "#/components/responses/Forbidden" }
        "404": { $ref: "#/components/responses/Error" }
        "503": { $ref: "#/components/responses/Overloaded" }
  /v1/streams/{stream}:
    get:
      summary: A stream's state summary.
      parameters: [{ $ref: "#/components/parameters/stream" }]
      responses:
        "200":
          description: The summary.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/StreamSummary" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "403": { $ref: "#/components/responses/Forbidden" }
        "404": { $ref: "#/components/responses/Error" }
    delete:
      summary: Forget a stream (it may then be bound to another model).
      parameters: [{ $ref: "#/components/parameters/stream" }]
      responses:
        "204": { description: Forgotten. }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "403": { $ref: "#/components/responses/Forbidden" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/streams:
    get:
      summary: Streams in name order, one page at a time.
      description: >-
        With --state redis:// a page is one or more Redis SCAN batches (in name order within
        the page), so it may hold a few more than `limit`, and `next` is a SCAN cursor.
      parameters:
        - name: after
          in: query
          description: The `next` of the previous page (opaque).
          schema: { type: string }
        - name: limit
          in: query
          schema: { type: integer, minimum: 1, maximum: 1000, default: 100 }
        - name: prefix
          in: query
          description: Only streams whose names start with this (within a token's own prefix).
          schema: { type: string }
      responses:
        "200":
          description: One page.
          content:
            application/json:
              schema:
                type: object
                required: [streams, next]
                properties:
                  streams:
                    type: array
                    items: { $ref: "#/components/schemas/StreamSummary" }
                  next: { type: string, nullable: true }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "403": { $ref: "#/components/responses/Forbidden" }
  /v1/streams/{stream}/view.png:
    get:
      summary: The last frame's maps as a grey picture, scaled up.
      parameters:
        - $ref: "#/components/parameters/stream"
        - name: layer
          in: query
          schema: { type: string, enum: [input, expectation, difference, filtered], default: input }
        - name: scale
          in: query
          description: Pixels per input value; without it, about 320 pixels on the longer side.
          schema: { type: integer, minimum: 1, maximum: 32 }
      responses:
        "200":
          description: A PNG.
          content:
            image/png:
              schema: { type: string, format: binary }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "403": { $ref: "#/components/responses/Forbidden" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/streams/{stream}/events:
    get:
      summary: The stream's steps as Server-Sent Events, while it lives.
      description: |
        `event: step` per stepped frame (retries are not steps), its data
        `{"stream","seq","gap","output","fault_score","statistic","alarm"}` (`output` as in a
        frame's reply, less a position's `units`; `statistic` what the score was made of: an unlabelled judge's statistic as the reply gives it, else the mean difference, `null` without an expectation; `alarm`
        is `fault_score >= 0.99`), and for a one-row model (a trace) `trace: {input,
        expectation, difference}`. The stream ends with `event: deleted` or `event: evicted`.
        Each event has an `id:`; a reconnect with `Last-Event-ID` is sent the events after it
        that the server still holds (the last 512), after `event: lagged` with
        `{"missed": N}` when some are gone. A client that falls behind the server's buffer
        skips ahead and is sent `event: lagged` the same way; the stream never waits for it.
        A comment line every 15 s keeps the connection alive.
      parameters:
        - $ref: "#/components/parameters/stream"
        - $ref: "#/components/parameters/lastEventId"
      responses:
        "200":
          description: The events.
          content:
            text/event-stream:
              schema: { type: string }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "403": { $ref: "#/components/responses/Forbidden" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/events:
    get:
      summary: Every stream's comings and goings, as Server-Sent Events, for an overview.
      description: |
        `created` and `stepped` (data: the stream's summary as `GET /v1/streams` lists it, plus
        `alarm`; at most one per stream every 250 ms, with its newest state), `deleted` and
        `evicted` (data: `{"stream"}`, and the eviction's `reason`: `idle` or `capacity`). A
        token bound to a prefix is sent only its streams' events. `id:`, `Last-Event-ID`,
        `lagged` and keep-alives as for a stream's events.
      parameters:
        - $ref: "#/components/parameters/lastEventId"
      responses:
        "200":
          description: The events.
          content:
            text/event-stream:
              schema: { type: string }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "403": { $ref: "#/components/responses/Forbidden" }
  /v1/models:
    get:
      summary: The models served.
      responses:
        "200":
          description: Every model.
          content:
            application/json:
              schema:
                type: object
                required: [models]
                properties:
                  models:
                    type: array
                    items: { $ref: "#/components/schemas/Model" }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "403": { $ref: "#/components/responses/Forbidden" }
  /healthz:
    get:
      summary: Alive. Needs no token; also served on --admin-addr.
      responses:
        "200": { description: Alive. }
  /readyz:
    get:
      summary: Models loaded, state store reachable, not shutting down, and periodic snapshots not failing (three in a row make it 503 until one succeeds). Needs no token; also served on --admin-addr.
      responses:
        "200": { description: Ready. }
        "503": { $ref: "#/components/responses/Overloaded" }
  /metrics:
    get:
      summary: Prometheus text format. Needs the metrics scope; on --admin-addr, no token.
      responses:
        "200":
          description: |
            expectd_http_request_duration_seconds{route,method,status} (histogram; the gRPC
            service's calls too, route the call's path, e.g.
            /inference.GRPCInferenceService/ModelInfer, method POST, status the HTTP status of
            its gRPC code: 200 OK, a refusal its native status, 499 CANCELLED),
            expectd_ws_message_duration_seconds, expectd_frames_total{model,transport},
            expectd_frames_rejected_total{reason}, expectd_fault_alarms_total{model},
            expectd_active_streams, expectd_stream_evictions_total{reason}, expectd_ws_connections,
            expectd_step_queue (frames waiting for a step thread),
            expectd_connections{listener="data"|"admin"|"grpc"}, expectd_connections_refused_total{listener},
            expectd_connections_closed_total{listener,reason},
            expectd_snapshots_total{result="ok"|"error"} (periodic snapshots),
            expectd_snapshot_last_success_timestamp_seconds (when the last of them succeeded).
          content:
            text/plain:
              schema: { type: string }
        "401": { $ref: "#/components/responses/Unauthorized" }
        "403": { $ref: "#/components/responses/Forbidden" }
  /v2:
    get:
      summary: "Open Inference Protocol: server metadata (name, version, extensions: binary_tensor_data, sequence). Needs the read scope."
      responses:
        "200": { description: "`{\"name\":\"expectd\",\"version\":..,\"extensions\":[..]}`" }
        "401": { $ref: "#/components/responses/OipError" }
        "403": { $ref: "#/components/responses/OipError" }
  /v2/health/live:
    get:
      summary: "Open Inference Protocol: live (200, empty body). Needs no token."
      responses:
        "200": { description: Live. }
  /v2/health/ready:
    get:
      summary: "Open Inference Protocol: ready, as /readyz. Needs no token."
      responses:
        "200": { description: Ready. }
        "503": { $ref: "#/components/responses/OipError" }
  /v2/models/{model}:
    get:
      summary: "Open Inference Protocol: a model's metadata: versions (the model's `version`), platform `expectd`, the input `frame` (FP32, [rows, cols]) and the outputs with their datatypes and shapes."
      parameters:
        - $ref: "#/components/parameters/model"
      responses:
        "200": { description: "`{\"name\",\"versions\",\"platform\",\"inputs\":[{\"name\",\"datatype\",\"shape\"}],\"outputs\":[..]}`" }
        "404": { $ref: "#/components/responses/OipError" }
        "401": { $ref: "#/components/responses/OipError" }
        "403": { $ref: "#/components/responses/OipError" }
  /v2/models/{model}/versions/{version}:
    get:
      summary: "Open Inference Protocol: the same, for the version served (another is 404)."
      parameters:
        - $ref: "#/components/parameters/model"
        - $ref: "#/components/parameters/version"
      responses:
        "200": { description: The model's metadata. }
        "404": { $ref: "#/components/responses/OipError" }
        "401": { $ref: "#/components/responses/OipError" }
        "403": { $ref: "#/components/responses/OipError" }
  /v2/models/{model}/ready:
    get:
      summary: "Open Inference Protocol: the model is served and the server ready (200, empty body)."
      parameters:
        - $ref: "#/components/parameters/model"
      responses:
        "200": { description: Ready. }
        "404": { $ref: "#/components/responses/OipError" }
        "503": { $ref: "#/components/responses/OipError" }
        "401": { $ref: "#/components/responses/OipError" }
        "403": { $ref: "#/components/responses/OipError" }
  /v2/models/{model}/versions/{version}/ready:
    get:
      summary: "Open Inference Protocol: the same, for the version served."
      parameters:
        - $ref: "#/components/parameters/model"
        - $ref: "#/components/parameters/version"
      responses:
        "200": { description: Ready. }
        "404": { $ref: "#/components/responses/OipError" }
        "503": { $ref: "#/components/responses/OipError" }
        "401": { $ref: "#/components/responses/OipError" }
        "403": { $ref: "#/components/responses/OipError" }
  /v2/models/{model}/infer:
    post:
      summary: "Open Inference Protocol: one inference (the frame stepped as on /v1/streams/{stream}/frames). Needs the write scope."
      description: |
        The body is the protocol's inference request: one input `frame` of the model's shape
        [rows, cols], FP32 (FP64, INT8..INT64 and UINT8..UINT64 are converted as JSON numbers
        are), as `data` (flat or nested numbers) or, with the binary tensor data extension, as
        little-endian binary data after the JSON (`Inference-Header-Content-Length` the JSON's
        length, the input's `binary_data_size` parameter its bytes). Parameters:
        `sequence_id` (a positive integer, named by its decimal text, or a stream name) is the
        native stream of that name; `sequence_start: true` starts it fresh, `sequence_end: true`
        removes it after the reply; without a sequence id the frame is stepped from a fresh state
        and nothing is kept; `seq` is the native seq (retries replayed, older ones `409`).
        `outputs` (each optionally `binary_data: true`; `binary_data_output: true` makes that the
        default) selects among the model's outputs: `output` (the task output's numbers: a
        position per axis, or the probabilities), `class` / `fault_type` (INT64; -1 normal),
        `fit_errors`, `units`, `track` ([x, y, radius]), the pair's `partner_output`,
        `partner_fit_errors`, `partner_units`, `partner_track`, `expectation`, `difference`
        ([rows, cols]) and `fault_score` ([1]); a member the native reply has as null is left
        out. The reply's parameters are `stream`, `seq`, `gap` and `replayed` (on a retry).
        Errors are `{"error": MESSAGE}` with the native API's statuses.
      parameters:
        - $ref: "#/components/parameters/model"
        - name: Inference-Header-Content-Length
          in: header
          description: Length of the JSON at the start of the body; binary tensor data follows it (also in the reply).
          schema: { type: integer, minimum: 0 }
      requestBody:
        content:
          application/json:
            schema: { type: object }
          application/octet-stream:
            schema: { type: string, format: binary }
      responses:
        "200": { description: "The protocol's inference response (binary outputs after the JSON, `Inference-Header-Content-Length` its length)." }
        "400": { $ref: "#/components/responses/OipError" }
        "401": { $ref: "#/components/responses/OipError" }
        "403": { $ref: "#/components/responses/OipError" }
        "404": { $ref: "#/components/responses/OipError" }
        "409": { $ref: "#/components/responses/OipError" }
        "413": { $ref: "#/components/responses/OipError" }
        "422": { $ref: "#/components/responses/OipError" }
        "429": { $ref: "#/components/responses/OipError" }
        "503": { $ref: "#/components/responses/OipError" }
  /v2/models/{model}/versions/{version}/infer:
    post:
      summary: "Open Inference Protocol: the same, for the version served."
      parameters:
        - $ref: "#/components/parameters/model"
        - $ref: "#/components/parameters/version"
      responses:
        "200": { description: The protocol's inference response. }
        "400": { $ref: "#/components/responses/OipError" }
        "401": { $ref: "#/components/responses/OipError" }
        "403": { $ref: "#/components/responses/OipError" }
        "404": { $ref: "#/components/responses/OipError" }
        "409": { $ref: "#/components/responses/OipError" }
        "413": { $ref: "#/components/responses/OipError" }
        "422": { $ref: "#/components/responses/OipError" }
        "429": { $ref: "#/components/responses/OipError" }
        "503": { $ref: "#/components/responses/OipError" }
components:
  parameters:
    model:
      name: model
      in: path
      required: true
      description: A model's name (`GET /v1/models`).
      schema: { type: string }
    version:
      name: version
      in: path
      required: true
      description: The model's `version` (`GET /v1/models`).
      schema: { type: string }
    lastEventId:
      name: Last-Event-ID
      in: header
      description: The `id` of the last event received, to resume after it.
      schema: { type: integer, minimum: 0 }
    stream:
      name: stream
      in: path
      required: true
      description: 1 to 128 characters from A-Z a-z 0-9 . _ ~ -, but not `.` or `..`
      schema: { type: string, pattern: "^[A-Za-z0-9._~-]{1,128}$", not: { enum: [".", ".."] } }
    fields:
      name: fields
      in: query
      description: Comma-separated subset of output, expectation, difference, fault_score (stream, seq, model and gap are always sent).
      schema: { type: string, example: "output,fault_score" }
  responses:
    OipError:
      description: An error of the Open Inference Protocol's routes, in its shape, with the native API's status.
      content:
        application/json:
          schema: { $ref: "#/components/schemas/OipError" }
    Error:
      description: A client error.
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    Unauthorized:
      description: No token, or one that is not valid (unauthorized).
      headers:
        WWW-Authenticate:
          schema: { type: string, example: "Bearer" }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    Forbidden:
      description: The token lacks the route's scope (forbidden), or the Origin or Host is not allowed (origin_not_allowed, host_not_allowed).
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    RateLimited:
      description: This token's (without tokens, this peer's) --rate-limit is used up; retry after the Retry-After header's seconds.
      headers:
        Retry-After:
          schema: { type: integer }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
    Overloaded:
      description: |
        Busy (overloaded: the step queue, --max-inflight, or the stream's own queue is full;
        too_many_connections: past --max-connections), not ready (not_ready), or with --state
        redis://, Redis unreachable (state_unavailable: nothing was stepped); retry after the
        Retry-After header's seconds. Shedding answers at once, without waiting for a step.
      headers:
        Retry-After:
          schema: { type: integer }
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
  schemas:
    OipError:
      type: object
      required: [error]
      properties:
        error: { type: string, description: The message (the native error's). }
    FrameRequest:
      type: object
      required: [frame]
      properties:
        model: { type: string, description: "Needed on a stream's first frame." }
        seq: { type: integer, format: int64, minimum: 0 }
        frame:
          type: array
          items: { type: number }
    FrameReply:
      type: object
      required: [stream, seq, model, gap]
      properties:
        stream: { type: string }
        seq: { type: integer, format: int64 }
        model: { type: string }
        gap: { type: boolean, description: "The seq skipped ahead: the stale expectation was not used." }
        replayed:
          type: boolean
          enum: [true]
          description: Sent only on a retry (the last seq and frame again), whose reply is the earlier one; nothing was stepped.
        output:
          type: object
          description: |
            By the model's readout: classes `{"class","label","probabilities"}`; positions
            `{"<axis>": pixels, .., "fit_errors", "units"}` (e.g. `x` for lane, `x`,`y` for hand);
            detectors `{"fault","fault_type","probabilities"}`. The saliency roles add
            `"track": {"x","y","radius"}`: where the tracker holds the target after this frame (the
            next frame's region is centred there; the axis values are the network's fit through this
            frame's region, and the two differ when the track was kept on a lost frame, re-acquired
            or exchanged). The saliency pair (the built-in hand model: both hands at once, the right
            hand first) adds `"partner"` in the same shape for the second target (the left hand).
          additionalProperties: true
        expectation:
          type: array
          nullable: true
          description: The prediction made at the previous frame; null on a stream's first frame and after a gap.
          items: { type: number }
        difference:
          type: array
          nullable: true
          description: >-
            Per input, |frame - expectation|. For a de-emphasising model with the two-frame surprise
            (the built-in lane model) it is the surprise the frame was filtered by: the smaller of its
            differences from the expectations of the last two frames, darker-than-expected inputs
            counting double. For the saliency roles (hand), what the salient regions removed (for a
            pair, the expectation is the larger of the two regions' weights per input). For the
            wafer model the detector reads the difference across the chamber's drift direction;
            `expectation` and `difference` here stay the plain prediction and |frame - expectation|.
          items: { type: number }
        fault_score: { type: number, minimum: 0, maximum: 1 }
        statistic:
          type: number
          minimum: 0
          description: >-
            Sent with `fault_score` by a model without a detector (`expectd train trace` without
            labels): the raw statistic its fault score calibrates, the mean squared difference in
            units of the prediction's residual spread per input. It keeps ranking frames however far
            out they are.
    StreamSummary:
      type: object
      required: [stream, model, last_seq, frames_seen, last_seen_unix_ms, last_fault_score]
      properties:
        stream: { type: string }
        model: { type: string }
        last_seq: { type: integer, format: int64 }
        frames_seen: { type: integer, format: int64 }
        last_seen_unix_ms: { type: integer, format: int64 }
        last_fault_score: { type: number }
    Model:
      type: object
      required: [name, kind, input, role, expectation, version, output]
      properties:
        name: { type: string }
        kind: { type: string, enum: [cross, lane, wafer, hand, trace] }
        input:
          type: object
          properties:
            rows: { type: integer }
            cols: { type: integer }
            len: { type: integer }
            range:
              type: array
              description: "[low, high]: the values the model was trained on (see Input ranges above)."
              items: { type: number }
              minItems: 2
              maxItems: 2
        role: { type: string, enum: [deemphasize, emphasize, saliency, saliency_pair, observe] }
        expectation: { type: string, enum: [task_hidden, predictor, a_priori] }
        version: { type: string, description: "CRC-32 of the model file." }
        output:
          type: object
          required: [type]
          properties:
            type: { type: string, enum: [classes, positions, fault, none] }
            labels: { type: array, items: { type: string } }
            axes: { type: array, items: { type: string } }
            fault_types: { type: array, items: { type: string } }
    Error:
      type: object
      required: [error]
      properties:
        error:
          type: object
          required: [code, message]
          properties:
            code:
              type: string
              enum: [bad_stream_name, model_conflict, stale_seq, seq_reused, shape_mismatch, not_finite,
                     not_finite_result, overloaded, unknown_model, model_required, malformed_json, bad_query,
                     bad_path, unsupported_media_type, bad_image, image_too_large, body_too_large, bad_body,
                     stream_not_found, layer_unavailable, not_found, method_not_allowed, not_websocket, not_ready,
                     internal, unauthorized, forbidden, origin_not_allowed, host_not_allowed, rate_limited,
                     too_many_connections, body_timeout, bad_request, uri_too_long, headers_too_large,
                     model_mismatch, state_unavailable, bad_tensor]
            message: { type: string }

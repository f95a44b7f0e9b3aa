openapi: 3.0.3
info:
  title: scantag retrieval daemon
  version: "1"
  description: |
    `scantag serve --model M --gallery G [--listen 127.0.0.1:7878] [--token T]`.
    Loopback by default. Writes (POST/DELETE /v1/entries) need
    `Authorization: Bearer <token>` when a token is configured (--token or
    $SCANTAG_TOKEN). A write is acknowledged (201/200) only after it is in the
    write-ahead log `G.wal` and fsynced; on start the log is replayed onto `G`
    (a torn tail from a crash is cut; a damaged record inside the log is
    skipped and reported, the records after it replayed); on SIGTERM or
    Ctrl-C the daemon drains requests, saves `G` atomically and empties the log.
    Every 4xx/5xx body is `{"error": "<what and where>"}`, axum's own
    refusals included (bad query strings, body limit, unknown routes and
    methods).

    Limits (#14): a request head must arrive within --header-timeout-ms
    (default 10 s; the connection is closed otherwise) and fit in 64 KiB; a
    whole request, body read included, within --request-timeout-ms (default
    30 s; answered 408); bodies up to --max-body (413); at most
    --max-connections connections at once. An entry's id, label and source
    are at most 1024 bytes; its metadata nests at most 32 levels and is at
    most 64 KiB as stored (re-serialised); its logvar arrays are empty or as
    wide as their means (422 otherwise), so every acknowledged write can be
    replayed from the log.
servers:
  - url: http://127.0.0.1:7878
paths:
  /v1/query:
    post:
      summary: Nearest gallery entries to a cloud, a code or a space vector.
      parameters:
        - {name: space, in: query, schema: {type: string, enum: [pose, shape, full, ae, person]}, description: PLY bodies only}
        - {name: k, in: query, schema: {type: integer, minimum: 1, maximum: 1000}, description: PLY bodies only}
        - {name: seed, in: query, schema: {type: integer}, description: PLY bodies only}
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/QueryRequest'}
          application/x-ply:
            schema: {type: string, format: binary, description: "a PLY point cloud (ascii or binary)"}
      responses:
        "200":
          description: Matches, nearest first (exact search).
          content:
            application/json:
              schema:
                type: object
                properties:
                  space: {type: string}
                  k: {type: integer}
                  matches: {type: array, items: {$ref: '#/components/schemas/Match'}}
                  # OpenAPI 3.0 ignores siblings of $ref, and a nullable allOf still
                  # checks null against Codes: null is its own branch.
                  codes: {anyOf: [{$ref: '#/components/schemas/Codes'}, {type: object, nullable: true, enum: [null]}], description: "codes of the query cloud (null for vector/codes queries)"}
        "400": {description: "malformed JSON or PLY, unknown field", content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "408": {description: "request not completed within --request-timeout-ms", content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "413": {description: body larger than --max-body, content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "422": {description: "wrong vector width, non-finite value, empty cloud, bad space or k, not exactly one of points/vector/codes", content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
  /v1/entries:
    post:
      summary: Add an entry (encoded from points, or given codes). Durable when acknowledged.
      security: [{bearer: []}]
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/AddRequest'}
      responses:
        "201": {description: Added, content: {application/json: {schema: {type: object, properties: {id: {type: string}}}}}}
        "400": {description: "malformed JSON, unknown field", content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "401": {description: missing or wrong bearer token, content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "408": {description: request not completed within --request-timeout-ms, content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "409": {description: an entry with this id exists, content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "413": {description: body larger than --max-body, content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "422": {description: "invalid codes or points; names, metadata or logvar widths over the limits", content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "503": {description: "replicated gallery (--gallery nats://…): the stream did not acknowledge the write; it may or may not be stored (docs/fleet.md)", content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
  /v1/entries/{id}:
    parameters:
      - {name: id, in: path, required: true, schema: {type: string}}
    get:
      summary: One entry with its codes.
      responses:
        "200": {description: The entry, content: {application/json: {schema: {$ref: '#/components/schemas/Entry'}}}}
        "404": {description: no such entry, content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
    delete:
      summary: Remove an entry. Durable when acknowledged.
      security: [{bearer: []}]
      responses:
        "200": {description: Removed, content: {application/json: {schema: {type: object, properties: {removed: {type: string}}}}}}
        "401": {description: missing or wrong bearer token, content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "404": {description: no such entry, content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
        "503": {description: "replicated gallery (--gallery nats://…): the stream did not acknowledge the write; it may or may not be stored (docs/fleet.md)", content: {application/json: {schema: {$ref: '#/components/schemas/Error'}}}}
  /v1/health:
    get:
      summary: Liveness and gallery size.
      responses:
        "200":
          description: ok
          content:
            application/json:
              schema:
                type: object
                properties:
                  status: {type: string, enum: [ok, degraded], description: "degraded: a replicated gallery's replica no longer follows its stream"}
                  entries: {type: integer}
                  model: {type: string}
                  pose_model: {type: string, description: "only with --pose-model: the model whose z_E the daemon's codes of posted clouds take"}
                  trained: {type: boolean, description: "the model (and the pose model, if any) trained"}
                  uptime_s: {type: number}
                  replication:
                    type: object
                    description: "only with --gallery nats://…/NAME (docs/fleet.md)"
                    properties:
                      stream: {type: string}
                      applied: {type: integer, description: last stream sequence applied here}
                      following: {type: boolean}
  /metrics:
    get:
      summary: Prometheus text format (requests by route and status, query latency histogram, gallery size).
      responses:
        "200": {description: metrics, content: {text/plain: {schema: {type: string}}}}
components:
  securitySchemes:
    bearer: {type: http, scheme: bearer}
  schemas:
    Error:
      type: object
      required: [error]
      properties: {error: {type: string}}
    QueryRequest:
      type: object
      additionalProperties: false
      description: Exactly one of points, vector, codes.
      properties:
        space: {type: string, enum: [pose, shape, full, ae, person], default: full, description: "person: labels ranked by the mean z_I of their entries (a match's id is the label, metadata.entries how many were averaged)"}
        k: {type: integer, minimum: 1, maximum: 1000, default: 5}
        points: {type: array, items: {type: array, items: {type: number}, minItems: 3, maxItems: 3}}
        vector: {type: array, items: {type: number}, description: a vector of the space's width}
        codes: {$ref: '#/components/schemas/Codes'}
        seed: {type: integer, description: resampling seed for points}
    AddRequest:
      type: object
      additionalProperties: false
      required: [label]
      description: Exactly one of points, codes.
      properties:
        id: {type: string, description: generated when absent}
        label: {type: string}
        metadata: {description: free JSON}
        source: {type: string}
        points: {type: array, items: {type: array, items: {type: number}, minItems: 3, maxItems: 3}}
        codes: {$ref: '#/components/schemas/Codes'}
    Codes:
      type: object
      description: As `scantag encode --json` prints them.
      properties:
        r: {type: array, items: {type: number}, minItems: 4, maxItems: 4}
        x: {type: array, items: {type: number}}
        z_r: {type: array, items: {type: number}}
        z_e: {type: array, items: {type: number}}
        z_i: {type: array, items: {type: number}}
        logvar_r: {type: array, items: {type: number}}
        logvar_e: {type: array, items: {type: number}}
        logvar_i: {type: array, items: {type: number}}
    Match:
      type: object
      properties:
        id: {type: string}
        label: {type: string}
        distance: {type: number, description: Euclidean distance in the queried space}
        metadata: {}
    Entry:
      type: object
      properties:
        id: {type: string}
        label: {type: string}
        metadata: {}
        source: {type: string}
        codes: {$ref: '#/components/schemas/Codes'}

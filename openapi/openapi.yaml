openapi: 3.1.0
info:
  title: bridgeseg
  version: 0.1.0
  description: |
    Zero-training semantic segmentation of bridge point clouds. Upload a scan, fetch its
    view 0, annotate it, submit a job, poll it, download the labelled points.
    With API keys configured every /v1 route needs `Authorization: Bearer KEY`; scans and jobs
    belong to the key that made them (another key gets 404). Errors are
    `{"error": {"code": "...", "message": "..."}}` with stable codes.
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
  parameters:
    range:
      name: Range
      in: header
      required: false
      description: one byte range (bytes=FIRST-LAST, bytes=FIRST-, bytes=-COUNT) to resume a download; answered 206
      schema: {type: string}
    id:
      name: id
      in: path
      required: true
      schema: {type: string, format: uuid}
    k:
      name: k
      in: path
      required: true
      description: view index, 0 = the annotated view
      schema: {type: integer, minimum: 0}
  schemas:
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
              description: |
                stable: unauthorized, not_found, invalid_id, unknown_format, upload_too_large,
                too_many_uploads, too_many_scans_preparing, too_many_jobs, quota_exceeded,
                insufficient_storage, empty_upload, upload_interrupted, scan_not_ready,
                scan_busy, invalid_multipart, payload_too_large, unknown_field, missing_field,
                invalid_params, over_budget, unknown_class, invalid_prompt,
                callback_not_allowed, invalid_idempotency_key, idempotency_key_reused,
                invalid_status, invalid_request, method_not_allowed, request_timeout,
                job_finished, job_not_done, internal; in a failed scan or job also
                invalid_scan, too_many_points, invalid_params, pipeline_failed,
                pipeline_panicked, out_of_memory, timeout, quarantined, worker_lost.
                429 and 507 answers carry Retry-After where waiting helps; answers given
                before the request body was read carry Connection: close.
            message: {type: string}
    Scan:
      type: object
      properties:
        id: {type: string, format: uuid}
        status: {type: string, enum: [preparing, ready, failed]}
        format: {type: [string, "null"]}
        bytes: {type: integer}
        sha256: {type: string}
        points: {type: [integer, "null"]}
        info: {type: [object, "null"], description: "format, bounds (world), properties, warnings"}
        views: {type: [integer, "null"], description: number of selected views}
        error: {oneOf: [{type: "null"}, {type: object}]}
        name: {type: [string, "null"], description: "the file name given at upload (?name=)"}
        stage: {type: [string, "null"], description: "preparation stage while preparing (reading, voxelising, visibility, rendering, writing views)"}
        progress: {type: number, minimum: 0, maximum: 1, description: "preparation progress (1 once ready)"}
        created_at: {type: integer, description: unix ms}
        updated_at: {type: integer}
    Job:
      type: object
      properties:
        id: {type: string, format: uuid}
        scan_id: {type: string, format: uuid}
        status: {type: string, enum: [queued, running, succeeded, failed, cancelled]}
        prompt_view: {type: integer, description: "the view the (first) prompt annotates"}
        prompt_views: {type: array, items: {type: integer}, description: "the views every prompt annotates, in the request's order"}
        stage: {type: [string, "null"]}
        progress: {type: number, minimum: 0, maximum: 1}
        attempts: {type: integer, description: "runs of this job that counted (interrupted ones are given back)"}
        crashes: {type: integer, description: "times the job's task process crashed; the second crash quarantines it"}
        interruptions: {type: integer, description: "times a server that stopped interrupted the job (its attempt given back)"}
        created_at: {type: integer}
        started_at: {type: [integer, "null"]}
        finished_at: {type: [integer, "null"]}
        timings: {type: [object, "null"], description: per-stage seconds}
        error: {oneOf: [{type: "null"}, {type: object}]}
        summary: {type: [object, "null"]}
  responses:
    Error:
      description: error
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
security:
  - bearer: []
paths:
  /:
    get:
      summary: "the web page: upload scans, paint the prompt, run jobs, see the result in 3D (embedded in the binary; uses only this API)"
      security: []
      responses:
        "200": {description: HTML, content: {text/html: {}}}
  /assets/{file}:
    parameters: [{name: file, in: path, required: true, schema: {type: string, enum: [app.js, viewer.js, app.css]}}]
    get:
      summary: the web page's scripts and style sheet
      security: []
      responses:
        "200": {description: the file, content: {text/javascript: {}, text/css: {}}}
        "404": {$ref: "#/components/responses/Error"}
  /healthz:
    get:
      summary: the process is up
      security: []
      responses:
        "200": {description: up}
  /readyz:
    get:
      summary: the database and the storage are reachable and this process's workers are alive
      description: >-
        Ready when the database answers and, in a process that runs workers (role worker or
        all), each of its workers runs. Every role also reports the fleet seen from the
        database: the live worker processes (renewed within the last 6 s) and the queue depth.
      security: []
      responses:
        "200":
          description: ready
          content:
            application/json:
              schema:
                type: object
                properties:
                  ready: {type: boolean}
                  role: {type: string, enum: [api, worker, all]}
                  database: {type: boolean}
                  backend: {type: string, enum: [sqlite, postgres]}
                  storage:
                    type: object
                    properties:
                      backend: {type: string, enum: [local, s3]}
                      ok: {type: boolean}
                  worker_id: {type: string, nullable: true, description: this process's worker id (none for role api)}
                  workers_alive: {type: integer, description: this process's workers running}
                  workers: {type: integer, description: this process's configured workers}
                  live_workers:
                    type: array
                    items:
                      type: object
                      properties:
                        id: {type: string}
                        host: {type: string}
                        slots: {type: integer}
                        running: {type: integer}
                        started_at: {type: integer, description: unix ms}
                        seen_at: {type: integer, description: unix ms}
                  queue:
                    type: object
                    properties:
                      jobs_queued: {type: integer}
                      scans_preparing: {type: integer}
        "503": {description: not ready (same body)}
  /metrics:
    get:
      summary: Prometheus text (queue depth, jobs by status, stage durations)
      security: []
      responses:
        "200": {description: metrics, content: {text/plain: {}}}
  /openapi.json:
    get:
      summary: this document as JSON
      security: []
      responses:
        "200": {description: the document}
  /v1/scans:
    post:
      summary: upload a scan (the body is the file, streamed to disk)
      parameters:
        - name: format
          in: query
          schema: {type: string, enum: [ply, las, laz, e57, xyz, txt, csv, pts]}
          description: overrides Content-Type; otherwise the format is sniffed
        - name: name
          in: query
          schema: {type: string, maxLength: 200}
          description: the file name to show for the scan (the web page sends the picked file's name)
      requestBody:
        required: true
        content:
          application/octet-stream: {}
      responses:
        "201":
          description: stored; parsing and view selection run in the background
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Scan"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
    get:
      summary: list scans (newest first)
      parameters:
        - {name: limit, in: query, schema: {type: integer, minimum: 1, maximum: 500, default: 50}}
        - {name: offset, in: query, schema: {type: integer, minimum: 0, default: 0}}
      responses:
        "200": {description: "{items, total, limit, offset}"}
  /v1/scans/{id}:
    parameters: [{$ref: "#/components/parameters/id"}]
    get:
      summary: a scan
      responses:
        "200":
          description: the scan
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Scan"}
        "404": {$ref: "#/components/responses/Error"}
    delete:
      summary: delete a scan, its jobs and their files
      responses:
        "204": {description: deleted}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
  /v1/scans/{id}/views:
    parameters: [{$ref: "#/components/parameters/id"}]
    get:
      summary: the selected views (the JSON of `bridgeseg views`)
      responses:
        "200": {description: views.json}
        "409": {$ref: "#/components/responses/Error"}
  /v1/scans/{id}/views/{k}/image.png:
    parameters: [{$ref: "#/components/parameters/id"}, {$ref: "#/components/parameters/k"}]
    get:
      summary: the rendered view
      responses:
        "200": {description: RGB PNG, content: {image/png: {}}}
        "404": {$ref: "#/components/responses/Error"}
  /v1/scans/{id}/views/{k}/index.npy:
    parameters: [{$ref: "#/components/parameters/id"}, {$ref: "#/components/parameters/k"}]
    get:
      summary: the pixel -> point index map (NumPy int32 H x W, -1 = no point)
      responses:
        "200": {description: .npy, content: {application/octet-stream: {}}}
        "404": {$ref: "#/components/responses/Error"}
  /v1/scans/{id}/views/{k}/fill:
    parameters:
      - {$ref: "#/components/parameters/id"}
      - {$ref: "#/components/parameters/k"}
      - {name: x, in: query, required: true, schema: {type: integer, minimum: 0}, description: column of the clicked pixel}
      - {name: y, in: query, required: true, schema: {type: integer, minimum: 0}, description: row of the clicked pixel}
    get:
      summary: "the painter's fill-surface tool: the connected surface under pixel (x, y), grown over neighbours that continue its tangent plane and normal (src/surface.rs)"
      responses:
        "200":
          description: "grayscale PNG of the view's size, 255 inside; header X-Fill-Pixels counts them (0 when no point is under the pixel)"
          content: {image/png: {}}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
  /v1/jobs:
    post:
      summary: segment a ready scan from its annotated view 0
      parameters:
        - name: Idempotency-Key
          in: header
          schema: {type: string, maxLength: 200}
          description: a retry with the same key and the same request returns the same job; the same key with another request is 422
      requestBody:
        required: true
        content:
          multipart/form-data:
            schema:
              type: object
              required: [scan_id, prompt]
              properties:
                scan_id: {type: string, format: uuid}
                prompt: {type: string, format: binary, description: "mask PNG of view 0 (or of prompt_view): gray class ids (255 = not annotated) or RGB palette. May repeat: several annotated views, each with its prompt_view"}
                prompt_view: {type: integer, minimum: 0, description: "the view the prompt annotates (default 0); annotate the view where the piers show. With several prompts, one prompt_view per prompt in the same order, each view at most once"}
                params: {type: string, description: "JSON: any subset of the pipeline parameters (not views/render), plus segmenter and callback_url"}
                classes: {type: string, description: "comma-separated class names the prompt may use"}
      responses:
        "200": {description: the existing job for this Idempotency-Key}
        "202":
          description: "queued; the body also has `prompt`: annotated pixels per class, the classes the result can contain, missing and sparse classes with warnings"
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Job"}
        "400": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "429": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
    get:
      summary: list jobs (newest first)
      parameters:
        - {name: status, in: query, schema: {type: string, enum: [queued, running, succeeded, failed, cancelled]}}
        - {name: scan_id, in: query, schema: {type: string, format: uuid}}
        - {name: limit, in: query, schema: {type: integer, minimum: 1, maximum: 500, default: 50}}
        - {name: offset, in: query, schema: {type: integer, minimum: 0, default: 0}}
      responses:
        "200": {description: "{items, limit, offset}"}
  /v1/jobs/{id}:
    parameters: [{$ref: "#/components/parameters/id"}]
    get:
      summary: a job's status, stage, progress, timings, error and summary
      responses:
        "200":
          description: the job
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Job"}
        "404": {$ref: "#/components/responses/Error"}
  /v1/jobs/{id}/cancel:
    parameters: [{$ref: "#/components/parameters/id"}]
    post:
      summary: cancel a queued or running job
      responses:
        "202": {description: cancelled or cancelling}
        "409": {$ref: "#/components/responses/Error"}
  /v1/jobs/{id}/result.ply:
    parameters: [{$ref: "#/components/parameters/id"}, {$ref: "#/components/parameters/range"}]
    get:
      summary: every input point with its properties and `label` (binary PLY)
      responses:
        "200": {description: PLY, content: {application/ply: {}}}
        "206": {description: the requested byte range (Content-Range says which)}
        "416": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
  /v1/jobs/{id}/result.las:
    parameters: [{$ref: "#/components/parameters/id"}, {$ref: "#/components/parameters/range"}]
    get:
      summary: the labelled points as LAS 1.4 (labels as classification codes)
      responses:
        "200": {description: LAS, content: {application/vnd.las: {}}}
        "206": {description: the requested byte range (Content-Range says which)}
        "416": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
  /v1/jobs/{id}/result.laz:
    parameters: [{$ref: "#/components/parameters/id"}, {$ref: "#/components/parameters/range"}]
    get:
      summary: the labelled points as LAZ
      responses:
        "200": {description: LAZ, content: {application/vnd.laszip: {}}}
        "206": {description: the requested byte range (Content-Range says which)}
        "416": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
  /v1/jobs/{id}/views/{k}/mask.png:
    parameters: [{$ref: "#/components/parameters/id"}, {$ref: "#/components/parameters/k"}]
    get:
      summary: the stored mask of view k (gray class ids; view 0 is the prompt)
      responses:
        "200": {description: PNG, content: {image/png: {}}}
        "404": {$ref: "#/components/responses/Error"}
  /v1/jobs/{id}/summary:
    parameters: [{$ref: "#/components/parameters/id"}]
    get:
      summary: the component inventory (the same document as /inventory, kept for older clients)
      responses:
        "200": {description: inventory JSON}
        "409": {$ref: "#/components/responses/Error"}
  /v1/jobs/{id}/inventory:
    parameters: [{$ref: "#/components/parameters/id"}]
    get:
      summary: >-
        component inventory: per class (points, AABB, upright OBB, length/width/height) and per
        instance (pier lines P1..Pn with columns P1.1.. and caps P1.C, deck spans S1.., parapet
        runs PL/PR, towers T, cables CL/CR, suspenders HL/HR, lights LL/LR: id, class, points,
        centroid, OBB, dimensions, station, side, pier line, touches, on), world coordinates,
        the input's CRS; a point's `instance` property in the result files is its index in
        `instances` (-1 none)
      responses:
        "200": {description: inventory JSON, content: {application/json: {}}}
        "409": {$ref: "#/components/responses/Error"}
  /v1/jobs/{id}/inventory.ifc:
    parameters: [{$ref: "#/components/parameters/id"}, {$ref: "#/components/parameters/range"}]
    get:
      summary: the inventory as IFC 4.3 (IFC4X3_ADD2; IfcBridge, IfcBridgeParts, one element per instance with its box and quantities; IfcMapConversion when the scan has a CRS)
      responses:
        "200": {description: IFC STEP file, content: {application/x-step: {}}}
        "206": {description: the requested byte range (Content-Range says which)}
        "416": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
  /v1/jobs/{id}/preview.bin:
    parameters: [{$ref: "#/components/parameters/id"}, {$ref: "#/components/parameters/range"}]
    get:
      summary: "the labelled cloud decimated for the web page's 3D viewer (at most 1 500 000 points: every ceil(n / 1.5 M)-th, in a fixed shuffled order so that any prefix is a uniform sample)"
      description: |
        Little endian: magic `BSPV` (4 bytes); u32 version = 1; u32 n (points in the preview);
        u32 points in the scan; u32 flags (bit 0: RGB present); u32 reserved; 3 x f64 centre
        (add it to a position for the scan's coordinates); then n x 3 f32 positions relative
        to the centre; n u8 class ids; n x 3 u8 RGB when flags bit 0 is set. 48 header bytes.
      responses:
        "200": {description: preview, content: {application/octet-stream: {}}}
        "206": {description: the requested byte range (Content-Range says which)}
        "416": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
  /v1/jobs/{id}/inventory.geojson:
    parameters: [{$ref: "#/components/parameters/id"}, {$ref: "#/components/parameters/range"}]
    get:
      summary: the inventory's footprints as GeoJSON (one Polygon Feature per instance, the scan's x/y; `crs` names the EPSG code when known)
      responses:
        "200": {description: GeoJSON FeatureCollection, content: {application/geo+json: {}}}
        "206": {description: the requested byte range (Content-Range says which)}
        "416": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}

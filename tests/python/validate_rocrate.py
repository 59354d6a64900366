"""Validate a release's Workflow Run RO-Crate offline, then read it back.

usage: python3 validate_rocrate.py OUT_DIR CACHE_DIR

The validator resolves the crate's JSON-LD `@context`
(https://w3id.org/ro/crate/1.1/context) over HTTP, through its requests-cache
HTTP cache; there is no network here, so the cache is seeded with the RO-Crate
context the `rocrate` package ships (RO-Crate 1.3, a superset of 1.1) with 1.1's
mappings where they differ and the validator runs with --offline.
Prints the validator's report; exits non-zero if the crate does not conform at
the REQUIRED level or cannot be read back with `rocrate`."""
import json
import os
import subprocess
import sys

import io

import requests
import urllib3
import requests_cache
import rocrate
from rocrate.rocrate import ROCrate

CONTEXTS = ["https://w3id.org/ro/crate/1.1/context"]
CONTEXT_1_1_DIFFERENCES = {
    "ComputationalWorkflow": "https://bioschemas.org/ComputationalWorkflow",
    "input": "https://bioschemas.org/ComputationalWorkflow#input",
    "output": "https://bioschemas.org/ComputationalWorkflow#output",
    "FormalParameter": "https://bioschemas.org/FormalParameter",
}


def seed(cache_path):
    data = os.path.join(os.path.dirname(rocrate.__file__), "data", "ro-crate.jsonld")
    with open(data) as f:
        context = json.load(f)
    terms = dict(context["@context"])
    # Where 1.1 maps a term differently (the Bioschemas terms moved in 1.2),
    # 1.1's mapping (docs/1.1/context.jsonld of the RO-Crate repository).
    terms.update(CONTEXT_1_1_DIFFERENCES)
    body = json.dumps({"@context": terms}).encode()
    session = requests_cache.CachedSession(str(cache_path), backend="sqlite", expire_after=-1)
    for url in CONTEXTS:
        req = requests.Request("GET", url).prepare()
        resp = requests.Response()
        resp.status_code = 200
        resp._content = body
        resp.url = url
        resp.request = req
        resp.raw = urllib3.response.HTTPResponse(
            body=io.BytesIO(body), status=200, preload_content=False, request_url=url,
            headers={"Content-Type": "application/ld+json"},
        )
        resp.headers["Content-Type"] = "application/ld+json"
        resp.encoding = "utf-8"
        session.cache.save_response(resp)
    session.close()


def main():
    out, cache = sys.argv[1], sys.argv[2]
    seed(cache)
    cmd = [
        "rocrate-validator", "-y", "--disable-color", "validate", "--offline",
        "--cache-path", cache, "-p", "workflow-run-crate-0.5",
        "-l", "required", out,
    ]
    r = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "COLUMNS": "200"})
    print("$ " + " ".join(cmd))
    print(r.stdout)
    print(r.stderr, file=sys.stderr)
    if r.returncode != 0:
        sys.exit(f"rocrate-validator exited with {r.returncode}")
    crate = ROCrate(out)
    wf = crate.mainEntity
    actions = [e for e in crate.get_entities() if "CreateAction" in e.type]
    files = [e for e in crate.get_entities() if "File" in e.type]
    print(json.dumps({
        "main_entity": wf.id, "main_entity_types": wf.type,
        "create_actions": len(actions), "files": len(files),
    }))


main()

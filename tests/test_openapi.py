"""openapi/openapi.json is generated from the app; this fails when it is stale."""

import json
from pathlib import Path

from service.cli import openapi_document

ROOT = Path(__file__).resolve().parents[1]


def test_openapi_document_is_current():
    committed = json.loads((ROOT / "openapi" / "openapi.json").read_text())
    current = json.loads(json.dumps(openapi_document(), sort_keys=True))
    assert committed == current, "openapi/openapi.json is stale: run `make openapi`"


def test_openapi_names_every_endpoint():
    paths = openapi_document()["paths"]
    for p in ("/v1/jobs", "/v1/jobs/{job_id}", "/v1/jobs/{job_id}/artifacts/{name}",
              "/v1/methods", "/healthz", "/readyz", "/metrics"):
        assert p in paths
    assert set(paths["/v1/jobs/{job_id}"]) == {"get", "delete"}
    assert "multipart/form-data" in paths["/v1/jobs"]["post"]["requestBody"]["content"]

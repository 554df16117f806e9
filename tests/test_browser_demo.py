"""The browser demo at ``/``, end to end in a real headless Chromium (Playwright).

The page is loaded from a real embedded service (``start_embedded``); the test uploads a
mesh it builds, waits for the job and looks at what the WebGL canvas shows. Screenshots
go to the test's tmp dir and to ``benchmarks/out/browser_demo/`` for a reviewer.

Skips (with the reason) without ``/usr/bin/chromium`` or the ``playwright`` package;
fails instead when ``SALIENCE_REQUIRE_BROWSER=1`` (CI). Setup::

    apt-get install -y chromium      # Debian's Chromium; never `playwright install`
    pip install playwright           # the wheel carries its driver
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from tests.conftest import ROOT, start_embedded
from tests.meshes import bumpy_sphere, encode

CHROMIUM = Path(os.environ.get("SALIENCE_CHROMIUM", "/usr/bin/chromium"))
REQUIRE_BROWSER = os.environ.get("SALIENCE_REQUIRE_BROWSER") == "1"
# Without the background-networking flags Chromium keeps trying Google's hosts, which
# this sandbox's closed network refuses; --disable-gpu leaves WebGL to SwiftShader.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
SHOTS = ROOT / "benchmarks" / "out" / "browser_demo"
VIEWPORT = {"width": 1280, "height": 900}
JOB_TIMEOUT_MS = 60_000

pytestmark = pytest.mark.slow


def _browser_missing() -> str | None:
    missing = []
    if not CHROMIUM.exists():
        missing.append(f"{CHROMIUM} (apt-get install -y chromium)")
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        missing.append("the playwright package (pip install playwright)")
    return " and ".join(missing) or None


def _require_browser() -> None:
    missing = _browser_missing()
    if missing:
        reason = f"browser demo test needs {missing}"
        if REQUIRE_BROWSER:
            pytest.fail(reason + " (required: SALIENCE_REQUIRE_BROWSER=1)")
        pytest.skip(reason)


@pytest.fixture(scope="module")
def browser():
    _require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS, headless=True)
        yield b
        b.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory, browser):
    srv = start_embedded(tmp_path_factory.mktemp("demo"))
    yield srv
    srv.close()


@pytest.fixture()
def page(browser, server):
    """A fresh page that records every request it makes and every script error."""
    context = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
    pg = context.new_page()
    pg.requests, pg.errors = [], []
    pg.on("request", lambda r: pg.requests.append(r.url))
    pg.on("pageerror", lambda e: pg.errors.append(str(e)))
    yield pg
    context.close()


@pytest.fixture(scope="module")
def mesh_obj() -> bytes:
    return encode(bumpy_sphere(), "obj")


# helpers ----------------------------------------------------------------------------


def open_demo(page, base: str) -> None:
    page.goto(base + "/")
    page.wait_for_selector("body[data-ready='1']", timeout=15_000)


def use_only(page, method: str) -> None:
    """Tick ``method`` alone (the page starts with the default method, learned)."""
    for box in page.locator("#methods input[data-method]").all():
        box.set_checked(box.get_attribute("data-method") == method)


def upload(page, data: bytes | dict[str, bytes], name: str = "bumpy.obj") -> dict:
    """Drop a file (or several, ``{name: bytes}``) into the picker, wait for the job,
    return the job as the API has it."""
    page.evaluate("document.body.dataset.jobStatus = ''")
    files = data if isinstance(data, dict) else {name: data}
    page.set_input_files("#file", files=[{"name": n, "mimeType": "application/octet-stream",
                                          "buffer": d} for n, d in files.items()])  # fmt: skip
    page.wait_for_selector(
        "body[data-job-status='succeeded'], body[data-job-status='failed']", timeout=JOB_TIMEOUT_MS
    )
    job_id = re.search(r"job=([0-9a-f]+)", page.url).group(1)
    job = page.evaluate("window.salience.state.job")
    assert job["id"] == job_id
    assert job["status"] == "succeeded", job
    return job


def wait_view(page, view: str) -> None:
    """Wait until the viewer reports (after rendering) that it shows ``view``."""
    page.wait_for_selector(f"#viewer[data-view='{view}']", timeout=20_000)


def shot(page, tmp_path: Path, name: str) -> np.ndarray:
    """Screenshot the viewer; save it to tmp_path and benchmarks/out; return RGB pixels."""
    from PIL import Image

    png = page.locator("#viewer").screenshot()
    (tmp_path / name).write_bytes(png)
    SHOTS.mkdir(parents=True, exist_ok=True)
    shutil.copy(tmp_path / name, SHOTS / name)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int16)


def page_shot(page, tmp_path: Path, name: str) -> None:
    page.screenshot(path=str(tmp_path / name))
    SHOTS.mkdir(parents=True, exist_ok=True)
    shutil.copy(tmp_path / name, SHOTS / name)


def background(page) -> np.ndarray:
    hex_ = page.evaluate("window.salience.viewer.then(v => v.module.BACKGROUND)")
    return np.array([int(hex_[i : i + 2], 16) for i in (1, 3, 5)], dtype=np.int16)


def centre(img: np.ndarray, frac: float = 0.1) -> np.ndarray:
    h, w, _ = img.shape
    dh, dw = int(h * frac / 2), int(w * frac / 2)
    return img[h // 2 - dh : h // 2 + dh, w // 2 - dw : w // 2 + dw].reshape(-1, 3)


def assert_shows_model(img: np.ndarray, bg: np.ndarray) -> None:
    corner = img[5, 5]
    assert np.abs(corner - bg).max() <= 3, f"corner {corner} is not the background {bg}"
    dist = np.abs(centre(img) - bg).max(axis=1)
    # The clear colour is exact, so any model pixel differs from it somewhere.
    assert (dist > 4).mean() > 0.95, "the centre of the canvas is background: no model drawn"


def mean_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).mean())


def assert_same_origin(page, base: str) -> None:
    # data: and blob: URLs (GLTFLoader's embedded images) never leave the page.
    away = [
        u
        for u in page.requests
        if not u.startswith(base + "/") and not u.startswith(("data:", "blob:"))
    ]
    assert not away, f"requests left the origin {base}: {away}"
    assert not page.errors, f"script errors: {page.errors}"


# the page in a browser ------------------------------------------------------------------


def test_upload_shows_saliency_and_colormap_switch_recolours(page, server, mesh_obj, tmp_path):
    open_demo(page, server.base)
    assert page.locator("#notice").is_hidden(), page.locator("#notice").inner_text()
    # The default method is learned (trained on human fixations).
    assert [b.get_attribute("data-method") for b in page.locator(
        "#methods input[data-method]:checked").all()] == ["learned"]
    job = upload(page, mesh_obj)
    assert job["spec"]["colormap"] == "heat" and job["spec"]["color_by"] == "learned"
    wait_view(page, "learned heat 0 single")
    bg = background(page)
    heat = shot(page, tmp_path, "01-saliency-heat.png")
    assert_shows_model(heat, bg)
    # The client colours vertices from _SALIENCY_LEARNED through /v1/colormaps; with the
    # job's own map that is the server's COLOR_0, to float precision.
    worst = page.evaluate("window.salience.viewer.then(v => v.instance.check())")
    assert worst < 1e-3, f"client colours differ from COLOR_0 by {worst}"

    page.select_option("#view-colormap", "gray")
    wait_view(page, "learned gray 0 single")
    gray = shot(page, tmp_path, "02-saliency-gray.png")
    assert_shows_model(gray, bg)
    assert mean_diff(heat, gray) > 5, "switching the colour map did not change the drawing"
    model = centre(gray)
    assert np.abs(model - model.mean(axis=1, keepdims=True)).max() <= 3, "gray map is not gray"
    # The legend is drawn from the same table: its ends are the gray map's ends.
    ends = page.evaluate("""() => {
        const c = document.querySelector('#legend-bar'), d = c.getContext('2d');
        return [Array.from(d.getImageData(0, 0, 1, 1).data),
                Array.from(d.getImageData(c.width - 1, 0, 1, 1).data)];
    }""")
    assert ends == [[0, 0, 0, 255], [255, 255, 255, 255]]
    assert "learned" in page.inner_text("#legend-title")

    # Every artifact has a download link, and a link downloads the artifact.
    names = [a["name"] for a in job["artifacts"]]
    assert page.locator("#downloads a").all_inner_texts() == names
    with page.expect_download() as dl:
        page.click("#downloads a:text-is('report.json')")
    report = json.loads(Path(dl.value.path()).read_text())
    assert report["spec"]["methods"]["learned"]["up"] == [0.0, 1.0, 0.0]
    assert_same_origin(page, server.base)


def test_a_gltf_with_its_bin_files_uploads_together(page, server, tmp_path):
    import trimesh

    files = trimesh.exchange.gltf.export_gltf(trimesh.Scene(bumpy_sphere()))
    assert any(name.endswith(".bin") for name in files)  # buffers are separate files
    open_demo(page, server.base)
    job = upload(page, files)
    assert job["input"]["format"] == "gltf" and job["input"]["name"] == "model.gltf"
    wait_view(page, "learned heat 0 single")
    assert_shows_model(shot(page, tmp_path, "12-gltf-with-bin.png"), background(page))


def test_changed_parameters_give_a_different_map(page, server, mesh_obj, tmp_path):
    """Only lee2005 is registered, so "switching method" is tested as two lee2005 jobs
    with different parameters: the parameter form is generated from its JSON schema."""
    open_demo(page, server.base)
    use_only(page, "lee2005")
    scales = page.locator("#param-lee2005-scales")
    assert scales.input_value() == "2, 3, 4, 5, 6"  # defaults are shown
    upload(page, mesh_obj)
    wait_view(page, "lee2005 heat 0 single")
    default = shot(page, tmp_path, "03-params-default.png")

    page.click("#methods details summary")
    scales.fill("6")
    page.select_option("#param-lee2005-normalisation", "minmax")
    job = upload(page, mesh_obj)
    assert job["spec"]["methods"]["lee2005"]["scales"] == [6.0]
    assert job["spec"]["methods"]["lee2005"]["normalisation"] == "minmax"
    wait_view(page, "lee2005 heat 0 single")
    changed = shot(page, tmp_path, "04-params-scale6-minmax.png")
    assert_shows_model(changed, background(page))
    assert mean_diff(default, changed) > 2, "different parameters drew the same map"
    assert_same_origin(page, server.base)


def test_lod_slider_and_side_by_side(page, server, mesh_obj, tmp_path):
    r = server.http.get("/v1/simplifiers")
    if r.status_code != 200 or not r.json().get("simplifiers"):
        pytest.skip(
            f"no simplifier available (GET /v1/simplifiers: {r.status_code}); the "
            "page hides its LOD controls then"
        )
    open_demo(page, server.base)
    assert page.locator("#lod-panel").is_visible()
    page.fill("#lod-ratios", "0.5, 0.1, 0.02")
    job = upload(page, mesh_obj)
    lods = job["stats"]["lods"]
    assert len(lods) == 3
    assert {"lod1.glb", "lod2.glb", "lod3.glb", "lods.glb"} <= {a["name"] for a in job["artifacts"]}
    wait_view(page, "learned heat 0 single")
    bg = background(page)
    original = shot(page, tmp_path, "05-lod0-original.png")
    # The table: the original and one row per level, with faces and Hausdorff numbers.
    rows = page.locator("#lod-table tbody tr")
    assert rows.count() == 4
    assert rows.nth(3).locator("td").nth(1).inner_text() == f"{lods[2]['faces']:,}"
    assert rows.nth(3).locator("td").nth(3).inner_text().endswith("%")

    page.fill("#lod-slider", "3")
    wait_view(page, "learned heat 3 single")
    assert page.inner_text("#lod-label") == f"LOD 3 · {lods[2]['faces']:,} faces"
    coarse = shot(page, tmp_path, "06-lod3.png")
    assert_shows_model(coarse, bg)
    assert mean_diff(original, coarse) > 1, "LOD 3 draws the same as the original"

    page.check("#compare")
    page.check("#wireframe")
    wait_view(page, "learned heat 3 side")
    side = shot(page, tmp_path, "07-lod3-side-by-side-wireframe.png")
    h, w, _ = side.shape
    left, right = side[:, : w // 2], side[:, w - w // 2 :]
    assert mean_diff(left, right) > 1, "side by side shows the same mesh twice"
    assert "original" in page.inner_text("#label-left")
    assert "LOD 3" in page.inner_text("#label-right")
    page_shot(page, tmp_path, "08-page-lods.png")
    assert_same_origin(page, server.base)


def test_smoothed_mesh_and_samples_are_shown(page, server, tmp_path):
    noisy = bumpy_sphere()
    noisy.vertices += np.random.default_rng(0).normal(0, 0.01, noisy.vertices.shape)
    open_demo(page, server.base)
    if page.locator("#lod-panel").is_visible():
        page.uncheck("#lod-enabled")
    page.check("#smooth-enabled")
    page.check("#sample-enabled")
    page.fill("#sample-points", "3000")
    job = upload(page, encode(noisy, "obj"))
    assert job["spec"]["smooth"]["s"] == 10 and job["spec"]["sample"]["points"] == 3000
    assert {"smoothed.glb", "samples.ply", "samples.npz"} <= {a["name"] for a in job["artifacts"]}
    wait_view(page, "learned heat 0 single")
    assert page.locator("#points-control").is_visible()
    page.wait_for_function("window.salience.viewer.then(v => !!v.instance.points)")
    bg = background(page)
    with_points = shot(page, tmp_path, "09-original-with-samples.png")
    page.uncheck("#points")
    wait_view(page, "learned heat 0 single")
    without = shot(page, tmp_path, "10-original.png")
    assert mean_diff(with_points, without) > 0.5, "the samples do not show"
    assert page.get_attribute("#lod-slider", "max") == "1"
    page.fill("#lod-slider", "1")
    wait_view(page, "learned heat 1 single")
    assert page.inner_text("#lod-label").startswith("smoothed · ")
    smoothed = shot(page, tmp_path, "11-smoothed.png")
    assert_shows_model(smoothed, bg)
    assert mean_diff(without, smoothed) > 0.2, "the smoothed mesh draws as the original"
    assert_same_origin(page, server.base)


def test_no_request_leaves_the_origin(page, server, tmp_path):
    """The whole flow (page, three.js, sample upload, job, every LOD) from one origin."""
    open_demo(page, server.base)
    page.evaluate("document.body.dataset.jobStatus = ''")
    page.click("#sample")
    page.wait_for_selector("body[data-job-status='succeeded']", timeout=JOB_TIMEOUT_MS)
    wait_view(page, "learned heat 0 single")
    shot(page, tmp_path, "09-sample-shape.png")
    n = int(page.get_attribute("#lod-slider", "max"))
    for level in range(1, n + 1):
        page.fill("#lod-slider", str(level))
        wait_view(page, f"learned heat {level} single")
    shot(page, tmp_path, f"09-sample-shape-lod{n}.png")
    assert "succeeded" in page.inner_text("#job-status")
    assert "100 %" in page.inner_text("#job-status")
    urls = page.requests
    assert any(u.endswith("?wait=1") for u in urls), "the page does not long-poll the job"
    assert any("/vendor/three/build/three.module.js" in u for u in urls)
    assert any(u.endswith("/artifacts/saliency.glb") for u in urls)
    assert_same_origin(page, server.base)


def test_api_errors_are_shown_as_the_api_words_them(page, server, mesh_obj):
    open_demo(page, server.base)
    use_only(page, "lee2005")
    page.click("#methods details summary")
    page.fill("#param-lee2005-epsilon_fraction", "5")
    # Dropped on the viewer, not the box: the whole page takes a drop.
    page.evaluate(
        """(text) => {
        const dt = new DataTransfer();
        dt.items.add(new File([text], "bumpy.obj", {type: "model/obj"}));
        document.querySelector("#viewer").dispatchEvent(
            new DragEvent("drop", {dataTransfer: dt, bubbles: true, cancelable: true}));
    }""",
        mesh_obj.decode(),
    )
    box = page.locator("#error")
    box.wait_for(state="visible")
    want = server.submit(mesh_obj, spec={"methods": {"lee2005": {"epsilon_fraction": 5}}})
    assert want.status_code == 422
    err = want.json()["error"]
    text = box.inner_text()
    assert err["code"] in text and err["message"] in text and err["field"] in text
    assert err["field"] == "spec.methods.lee2005.epsilon_fraction"


def test_without_three_the_page_says_npm_ci(page, server, tmp_path):
    # As if node_modules were missing: the vendor mounts answer 404.
    page.route("**/vendor/three/**", lambda route: route.fulfill(status=404, body="not found"))
    open_demo(page, server.base)  # the forms still load
    note = page.locator("#notice")
    note.wait_for(state="visible")
    assert "npm ci" in note.inner_text()
    assert page.locator("#file").is_enabled()
    page_shot(page, tmp_path, "10-page-without-three.png")


def test_api_key_prompt(browser, tmp_path_factory, mesh_obj, tmp_path):
    srv = start_embedded(
        tmp_path_factory.mktemp("demo-key"), workers=1, extra_env={"SALIENCE_API_KEYS": "demo-key"}
    )
    context = browser.new_context(viewport=VIEWPORT, accept_downloads=True)
    try:
        page = context.new_page()
        page.goto(srv.base + "/")
        panel = page.locator("#key-panel")
        panel.wait_for(state="visible")
        assert "API key" in page.inner_text("#key-message")
        assert page.locator("#error").inner_text().startswith("unauthorized")
        page_shot(page, tmp_path, "11-api-key-prompt.png")
        page.fill("#api-key", "demo-key")
        page.click("#key-form button")
        page.wait_for_selector("body[data-ready='1']", timeout=15_000)
        assert panel.is_hidden()
        # The key travels with the upload, the long polls, the GLB loads and downloads.
        upload(page, mesh_obj)
        wait_view(page, "learned heat 0 single")
        with page.expect_download() as dl:
            page.click("#downloads a:text-is('report.json')")
        assert json.loads(Path(dl.value.path()).read_text())["spec"]["colormap"] == "heat"
    finally:
        context.close()
        srv.close()


# the routes, without a browser --------------------------------------------------------------


@pytest.fixture()
def client(tmp_path, monkeypatch):
    from service import app as app_module

    monkeypatch.setenv("SALIENCE_DATA_DIR", str(tmp_path))
    return TestClient(app_module.create_app())


def test_page_and_vendor_routes(client):
    from service.intake import formats

    page = client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    from service.intake.gltf import RESOURCE_SUFFIXES

    accepted = ",".join((*formats.EXTENSIONS, *RESOURCE_SUFFIXES, ".gz"))
    assert f'accept="{accepted}"' in page.text
    assert ",".join(formats.EXTENSIONS) + " (or gzipped);" in page.text  # the drop box
    assert client.get("/static/app.js").headers["content-type"].startswith("text/javascript")
    if (ROOT / "node_modules" / "three" / "build" / "three.module.js").exists():
        assert client.get("/vendor/three/build/three.module.js").status_code == 200
        assert client.get("/vendor/three/addons/loaders/GLTFLoader.js").status_code == 200


def test_without_node_modules_the_page_still_loads(tmp_path, monkeypatch):
    from service import app as app_module
    from service.routes import demo

    monkeypatch.setenv("SALIENCE_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setattr(demo, "THREE_DIR", tmp_path / "no-node-modules" / "three")
    client = TestClient(app_module.create_app())
    assert client.get("/").status_code == 200
    assert client.get("/static/viewer.js").status_code == 200
    r = client.get("/vendor/three/build/three.module.js")
    assert r.status_code == 404 and "error" in r.json()


def test_colormaps_endpoint_is_generated_from_the_server_tables(client):
    from workers import colormaps

    body = client.get("/v1/colormaps").json()
    assert body["default"] == colormaps.DEFAULT
    assert [c["name"] for c in body["colormaps"]] == colormaps.names()
    for c in body["colormaps"]:
        assert np.allclose(c["srgb"], colormaps.lut(c["name"]), atol=1e-6)


def test_static_files_load_nothing_from_elsewhere():
    """No absolute URL in the page's own files: everything comes from this origin."""
    for path in (ROOT / "service" / "static").rglob("*"):
        if path.is_file():
            assert not re.search(r"(https?:)?//[a-z0-9.-]+\.[a-z]{2,}/", path.read_text(), re.I), (
                f"{path.name} names another origin"
            )


def test_salient_regions_toggle_shows_the_segmentation(page, server, mesh_obj, tmp_path):
    """The "Salient regions" panel adds spec.segment (and its method); the mask is one
    more "Colour by" choice on the same model (002 Sec. 5.2)."""
    open_demo(page, server.base)
    page.check("#segment-enabled")
    page.select_option("#segment-method", "spectral")
    job = upload(page, mesh_obj)
    assert job["spec"]["segment"]["saliency"] == "spectral"
    assert "spectral" in job["spec"]["methods"]
    assert {"segments.npz", "segmentation.glb"} <= {a["name"] for a in job["artifacts"]}
    wait_view(page, "learned heat 0 single")
    bg = background(page)
    saliency = shot(page, tmp_path, "09-before-regions.png")
    options = page.locator("#view-method option").all_inner_texts()
    assert "salient regions (segment)" in options
    page.select_option("#view-method", label="salient regions (segment)")
    wait_view(page, "salient_regions heat 0 single")
    regions = shot(page, tmp_path, "10-salient-regions.png")
    assert_shows_model(regions, bg)
    assert mean_diff(saliency, regions) > 1, "the regions view draws the saliency map"
    assert_same_origin(page, server.base)


def test_registered_scans_integrate_into_a_point_set_that_is_shown(page, server, tmp_path):
    """The "registered scans" box sends spec.integrate with the segmenting method only;
    the viewer draws integrated.glb's points coloured by the map (002 Sec. 5.3)."""
    from tests.test_scan_integration import _scan

    top, _ = _scan(4, (0, 0, 0), lambda c: c[:, 2] > -0.3, bump=True)
    bottom, _ = _scan(4, (17, 29, 41), lambda c: c[:, 2] < 0.3, bump=True)
    open_demo(page, server.base)
    page.check("#segment-enabled")
    page.select_option("#segment-method", "spectral")
    page.check("#integrate-enabled")
    job = upload(page, {"top.ply": top.export(file_type="ply"),
                        "bottom.ply": bottom.export(file_type="ply")})
    assert job["spec"]["integrate"] and list(job["spec"]["methods"]) == ["spectral"]
    assert {a["name"] for a in job["artifacts"]} == {"integrated.ply", "integrated.glb",
                                                     "report.json"}
    wait_view(page, "spectral heat 0 single")
    assert page.inner_text("#lod-label").startswith("integrated · ")
    worst = page.evaluate("window.salience.viewer.then(v => v.instance.check())")
    assert worst < 1e-3, f"the points' colours differ from integrated.glb's COLOR_0 by {worst}"
    img = shot(page, tmp_path, "12-integrated-scans.png")
    bg = background(page)
    drawn = np.abs(img - bg).max(axis=2) > 4
    assert 0.02 < drawn.mean() < 0.9, "no points drawn (or a filled surface)"
    assert_same_origin(page, server.base)

"""``focalstack view``: the static viewer page, driven in a real headless Chromium (Selenium).

The oracle of every picture is the Python product of the same file (``products.refocus`` for
``focalstack refocus --depth``, ``products.view`` for ``focalstack views --at``) mapped to 8-bit
sRGB as the PNG previews are (colour-science), with the white level the page was given. The
scene is two textured planes at known depths, so that a wrong depth, viewpoint or aperture
gives a visibly different picture and click-to-focus has an analytic answer.
"""

import base64
import io
import json
import os
from pathlib import Path
from urllib.parse import parse_qs

import numpy as np
import pytest
from scipy import ndimage
from test_products import make_camera, planar_lightfield, texture

from focalstack.cli import main
from focalstack.describe import describe_lines, summary
from focalstack.files import LightField, read_lightfield, write_lightfield, write_stack
from focalstack.lightfield import products, synthesis, viewer
from focalstack.recon.metrics import score_lightfield

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
CAMERA = make_camera(views=(7, 7), resolution=(48, 64))
DIFF_GAIN = 4  # the page's |difference| pane gain (viewer.js)
NEAR_Z, FAR_Z = 0.6, 2.2  # the left and the right half of the scene [m]


def two_planes(camera, margin: int) -> LightField:
    """Left half a texture at NEAR_Z, right half another at FAR_Z (fine detail: up to 0.12 cycles/px)."""
    ny, nx = (n + 2 * margin for n in camera.resolution)
    y, x = np.meshgrid(np.arange(ny) - (ny - 1) / 2, np.arange(nx) - (nx - 1) / 2, indexing="ij")
    data = np.zeros((*camera.views, ny, nx))
    for q, p, u, v in products.grid_views(camera):
        near, far = (float(products.shear_of_depth(camera, z)) * np.array([u, v]) / camera.pixel_pitch
                     for z in (NEAR_Z, FAR_Z))
        data[q, p] = np.where(x - near[0] < 0, texture(x - near[0], y - near[1], seed=3),
                              texture(x - far[0], y - far[1], seed=4))
    return LightField(data, camera, margin)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("viewer")
    truth = two_planes(CAMERA, margin=12)
    noisy = LightField(truth.data + np.random.default_rng(0).normal(0, 0.02, truth.data.shape) * CAMERA.open_cells[..., None, None],
                       CAMERA, truth.margin, {"made": "test_viewer"})
    blurred = LightField(ndimage.uniform_filter(truth.data, size=(1, 1, 5, 5)), CAMERA, truth.margin, {"made": "blurred"})
    paths = {"lf": folder / "rec.exr", "lf2": folder / "blurred.exr", "truth": folder / "truth.exr",
             "stack": folder / "stack.exr"}
    write_lightfield(paths["lf"], noisy)
    write_lightfield(paths["lf2"], blurred)
    write_lightfield(paths["truth"], truth)
    write_stack(paths["stack"], synthesis.synthesize_stack(truth))
    assert main(["view", str(paths["lf"]), str(paths["lf2"]), "--truth", str(paths["truth"]), "--stack",
                 str(paths["stack"]), "-o", str(folder / "page")]) == 0
    return {**paths, "page": folder / "page"}


# ---------------------------------------------------------------------- the command
def test_view_writes_a_self_contained_page(files):
    page = files["page"]
    assert sorted(p.name for p in page.iterdir()) == ["data.js", "index.html", "viewer.js"]
    for name in ("index.html", "viewer.js"):
        text = (page / name).read_text()
        assert "http://" not in text and "https://" not in text and "//cdn" not in text
    html = (page / "index.html").read_text()
    assert '<script src="data.js"></script>' in html and '<script src="viewer.js"></script>' in html
    script = (page / "data.js").read_text()
    data = json.loads(script[script.index("=") + 1:].rstrip().rstrip(";"))
    lf = read_lightfield(files["lf"])
    assert data["white"] == pytest.approx(viewer.white_level(lf))
    entry = data["lightfields"][0]
    assert entry["header"]["provenance"] == {"made": "test_viewer"}
    # The 8-bit square-root code keeps every sample within half a code step of its value.
    views = lf.data[CAMERA.open_cells]
    decoded = viewer.decode(entry, views.shape)
    lo, span = entry["lo"], entry["hi"] - entry["lo"]
    t = np.sqrt((views - lo) / span)  # x = lo + t^2 span, t rounded to 1/255: |dx| <= (2 t / 510 + 1 / 510^2) span
    assert np.all(np.abs(decoded - views) <= (t / 255 + 1 / 510**2) * span * (1 + 1e-6) + 1e-7)
    assert len(entry["score"]["re"]) > 3 and len(data["stack"]["weights"]) == CAMERA.n_planes
    assert [len(data["lightfields"]), data["truth"]["source"]] == [2, str(files["truth"])]


def _refusal(args, capsys):
    status = main(args)
    err = capsys.readouterr().err.strip()
    assert status == 2 and err.startswith("focalstack: error: ") and "\n" not in err
    return err


def test_view_bad_input(files, tmp_path, capsys):
    out = tmp_path / "page"
    err = _refusal(["view", str(files["stack"]), "-o", str(out)], capsys)
    assert str(files["stack"]) in err and "focal stack" in err
    other = tmp_path / "other.exr"
    write_lightfield(other, two_planes(make_camera(views=(5, 5), resolution=(48, 64)), margin=4))
    err = _refusal(["view", str(files["lf"]), "--truth", str(other), "-o", str(out)], capsys)
    assert str(other) in err and "views" in err
    err = _refusal(["view", str(files["lf"]), "--stack", str(files["truth"]), "-o", str(out)], capsys)
    assert str(files["truth"]) in err
    small = tmp_path / "small_stack.exr"
    write_stack(small, synthesis.synthesize_stack(two_planes(make_camera(views=(5, 5), resolution=(40, 64)), margin=4)))
    err = _refusal(["view", str(files["lf"]), "--stack", str(small), "-o", str(out)], capsys)
    assert str(small) in err and "resolution" in err
    assert not out.exists()
    blocker = tmp_path / "file"
    blocker.write_text("")
    err = _refusal(["view", str(files["lf"]), "-o", str(blocker / "page")], capsys)
    assert str(blocker) in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "other.exr", "small_stack.exr"]


# ---------------------------------------------------------------------- the page in Chromium
@pytest.fixture(scope="module")
def browser():
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not os.access(p, os.X_OK)]
    if missing:
        pytest.fail(f"the browser tests need Debian's chromium and chromium-driver ({', '.join(missing)} missing): "
                    "run `make setup` as root or `apt-get install chromium chromium-driver`")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader", "--window-size=1400,1000"):
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=CHROMEDRIVER), options=options)
    driver.set_script_timeout(60)
    yield driver
    driver.quit()


def _open(driver, page: Path, fragment: str = ""):
    driver.get("about:blank")
    driver.get(page.resolve().as_uri() + "/index.html" + (f"#{fragment}" if fragment else ""))
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, 30).until(  # the data are inflated asynchronously after the load event
        lambda d: d.execute_script("return !!(window.focalstackViewer && window.focalstackViewer.ready)"))
    _settle(driver)


def _settle(driver):
    """Wait for two animation frames: the page draws the frame after a change."""
    driver.execute_async_script("const done = arguments[arguments.length - 1];"
                                "requestAnimationFrame(() => requestAnimationFrame(done));")


def _state(driver) -> dict[str, float | str]:
    query = parse_qs(driver.execute_script("return location.hash").lstrip("#"))
    return {k: (v[0] if k in ("panel", "renderer", "epi") else float(v[0])) for k, v in query.items()}


def _pixels(driver, element_id: str = "main") -> np.ndarray:
    from PIL import Image

    url = driver.execute_script(f"return document.getElementById('{element_id}').toDataURL('image/png')")
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("L"), dtype=float)


def _scale(driver) -> float:
    """Screen pixels per image pixel of the main canvas."""
    return driver.execute_script("const c = document.getElementById('main'); return c.clientWidth / c.width")


def _pane(canvas: np.ndarray, k: int) -> np.ndarray:
    ny, nx = CAMERA.resolution
    return canvas[:, k * (nx + 4): k * (nx + 4) + nx]


def _srgb(image: np.ndarray, white: float) -> np.ndarray:
    import colour

    return np.round(colour.cctf_encoding(np.clip(image / white, 0, 1), function="sRGB") * 255)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.ravel(), b.ravel())[0, 1])


def _oracle(lf: LightField, state: dict) -> np.ndarray:
    """What `focalstack refocus --depth` (aperture 1, centred) or `focalstack views --at` (pinhole) gives.

    A partly closed aperture keeps the cells within that fraction of the outermost open cell's
    radius: `refocus` of the light field with the other cells zeroed, rescaled to their count.
    """
    if state["aperture"] == 0:
        return products.view(lf, state["u"], state["v"])
    assert state["u"] == state["v"] == 0
    cam = lf.camera
    radius = np.hypot(*np.meshgrid(cam.v_coords, cam.u_coords, indexing="ij"))
    keep = cam.open_cells & (radius <= state["aperture"] * radius[cam.open_cells].max() * (1 + 1e-9))
    masked = LightField(lf.data * keep[:, :, None, None], cam, lf.margin)
    return products.refocus(masked, object_distance=state["depth"]) * cam.n_open / keep.sum()


STATES = {  # fragment -> the depth whose picture it must not resemble
    "refocus-near": ("depth=0.6&u=0&v=0&aperture=1", 2.2),
    "refocus-far": ("depth=2.2&u=0&v=0&aperture=1", 0.6),
    "view-off-centre": ("depth=1&u=0.0011&v=-0.0006&aperture=0&exposure=-1", None),
    "half-aperture": ("depth=0.6&u=0&v=0&aperture=0.5", None),
}


@pytest.mark.parametrize("renderer", ["webgl", "2d"])
@pytest.mark.parametrize("name", STATES)
def test_canvas_matches_refocus_and_views(browser, files, name, renderer):
    """WebGL2 and the CPU fallback (``renderer=2d``) both draw what the Python products compute."""
    fragment, wrong = STATES[name]
    _open(browser, files["page"], fragment + ("&renderer=2d" if renderer == "2d" else ""))
    assert browser.execute_script("return window.focalstackViewer.renderer()") == \
        ("2D canvas (CPU)" if renderer == "2d" else "WebGL2")
    state = _state(browser)
    for key, value in parse_qs(fragment).items():
        assert state[key] == pytest.approx(float(value[0]))
    state.pop("renderer", None)
    canvas = _pixels(browser)
    white = viewer.white_level(read_lightfield(files["lf"])) / 2 ** state.get("exposure", 0)
    for k, path in enumerate((files["lf"], files["truth"])):
        lf = read_lightfield(path)
        expected = _srgb(_oracle(lf, state), white)
        assert _corr(_pane(canvas, k), expected) >= 0.99
        assert np.abs(_pane(canvas, k) - expected).mean() < 2.0
        if wrong is not None:  # the test can tell depths apart
            assert _corr(_pane(canvas, k), _srgb(products.refocus(lf, object_distance=wrong), white)) < 0.95
    rec, true = read_lightfield(files["lf"]), read_lightfield(files["truth"])
    diff = _srgb(4 * np.abs(_oracle(rec, state) - _oracle(true, state)), white)
    assert _corr(_pane(canvas, 2), diff) >= 0.95  # |difference| x 4 of small noise: 8-bit rounding shows


def test_page_loads_without_console_errors_and_stays_offline(browser, files):
    browser.get_log("performance")  # drop earlier entries
    _open(browser, files["page"], "depth=1&panel=curve")
    assert [e for e in browser.get_log("browser") if e["level"] in ("SEVERE", "WARNING")] == []
    urls = [json.loads(e["message"])["message"]["params"]["request"]["url"] for e in browser.get_log("performance")
            if json.loads(e["message"])["message"]["method"] == "Network.requestWillBeSent"]
    assert any(u.endswith("/data.js") for u in urls) and any(u.endswith("/viewer.js") for u in urls)
    assert all(u.startswith(("file://", "about:", "data:")) for u in urls), urls


def test_sliders_and_drag_change_the_fragment_and_the_picture(browser, files):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    rec = read_lightfield(files["lf"])
    white = viewer.white_level(rec)
    _open(browser, files["page"], "depth=0.6&u=0&v=0&aperture=1")
    before = _pixels(browser)
    slider = browser.find_element(By.ID, "depth")
    for _ in range(40):
        slider.send_keys(Keys.ARROW_RIGHT)
    _settle(browser)
    state = _state(browser)
    near, far = viewer.depth_range(rec)
    step = 400 * (1 / state["depth"] - 1 / near) / (1 / far - 1 / near)  # 400 steps even in 1/z (viewer.js)
    assert state["depth"] > 0.6 and step == pytest.approx(round(step), abs=1e-3)
    after = _pixels(browser)
    assert _corr(_pane(after, 0), _srgb(products.refocus(rec, object_distance=state["depth"]), white)) >= 0.99
    assert np.abs(after - before).mean() > 1

    aperture = browser.find_element(By.ID, "aperture")
    aperture.send_keys(Keys.HOME)  # closed to a pinhole: the central view
    _settle(browser)
    assert _state(browser)["aperture"] == 0
    assert _corr(_pane(_pixels(browser), 0), _srgb(products.view(rec, 0, 0), white)) >= 0.99

    canvas = browser.find_element(By.ID, "main")
    width, scale = canvas.size["width"], _scale(browser)
    ActionChains(browser).move_to_element_with_offset(canvas, -width // 2 + 90, 0).click_and_hold() \
        .move_by_offset(40, -20).release().perform()
    _settle(browser)
    state = _state(browser)
    grid = CAMERA.du * (CAMERA.views[1] - 1)  # one image width of drag crosses the whole grid
    assert state["u"] == pytest.approx(40 / (CAMERA.resolution[1] * scale) * grid, rel=0.05)
    assert state["v"] == pytest.approx(-20 / (CAMERA.resolution[0] * scale) * grid, rel=0.05)
    assert _corr(_pane(_pixels(browser), 0), _srgb(products.view(rec, state["u"], state["v"]), white)) >= 0.99

    canvas.send_keys(Keys.ARROW_LEFT)
    _settle(browser)
    assert _state(browser)["u"] == pytest.approx(state["u"] - CAMERA.du / 4, rel=1e-4)


@pytest.mark.parametrize("column, depth", [(12, NEAR_Z), (52, FAR_Z)])
def test_click_focuses_on_the_depth_there(browser, files, column, depth):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    _open(browser, files["page"], "depth=1&aperture=1")
    canvas = browser.find_element(By.ID, "main")
    scale = _scale(browser)
    x = (column + 0.5) * scale - canvas.size["width"] / 2
    y = (CAMERA.resolution[0] / 2 + 0.5) * scale - canvas.size["height"] / 2
    ActionChains(browser).move_to_element_with_offset(canvas, int(x), int(y)).click().perform()
    _settle(browser)
    found = _state(browser)["depth"]
    # Within a quarter pixel of disparity per view step of the plane there.
    shear = products.shear_of_depth(CAMERA, [found, depth])
    assert abs(shear[0] - shear[1]) * CAMERA.du / CAMERA.pixel_pitch < 0.25


def test_colour_light_field(browser, tmp_path):
    grey = two_planes(CAMERA, margin=4)
    lf = LightField(np.stack([grey.data, 0.5 * grey.data, grey.data[:, :, :, ::-1]], axis=-1), CAMERA, 4)
    write_lightfield(tmp_path / "rgb.exr", lf)
    assert main(["view", str(tmp_path / "rgb.exr"), "-o", str(tmp_path / "page")]) == 0
    _open(browser, tmp_path / "page", "depth=0.6")
    url = browser.execute_script("return document.getElementById('main').toDataURL('image/png')")
    from PIL import Image

    canvas = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("RGB"), dtype=float)
    expected = _srgb(products.refocus(lf, object_distance=0.6), viewer.white_level(lf))
    for c in range(3):
        assert _corr(canvas[..., c], expected[..., c]) >= 0.99


@pytest.mark.parametrize("renderer", ["webgl", "2d"])
def test_colour_light_field_beside_its_truth(browser, tmp_path, renderer):
    """Colour light fields take one texture array each (grey ones share one): all three panes still match."""
    grey = two_planes(CAMERA, margin=4)
    truth = LightField(np.stack([grey.data, 0.5 * grey.data, grey.data[:, :, :, ::-1]], axis=-1), CAMERA, 4)
    rec = LightField(ndimage.uniform_filter(truth.data, size=(1, 1, 3, 3, 1)), CAMERA, 4)
    write_lightfield(tmp_path / "rgb.exr", rec)
    write_lightfield(tmp_path / "truth.exr", truth)
    assert main(["view", str(tmp_path / "rgb.exr"), "--truth", str(tmp_path / "truth.exr"), "-o", str(tmp_path / "page")]) == 0
    _open(browser, tmp_path / "page", "depth=0.6" + ("&renderer=2d" if renderer == "2d" else ""))
    from PIL import Image

    url = browser.execute_script("return document.getElementById('main').toDataURL('image/png')")
    canvas = np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("RGB"), dtype=float)
    white = viewer.white_level(rec)
    a, b = (products.refocus(lf, object_distance=0.6) for lf in (rec, truth))
    for k, expected in enumerate((a, b, DIFF_GAIN * np.abs(a - b))):
        for c in range(3):
            assert _corr(_pane(canvas[..., c], k), _srgb(expected[..., c], white)) >= 0.97


def test_panels_stack_and_header(browser, files):
    from selenium.webdriver.common.by import By

    _open(browser, files["page"], "depth=1&panel=stack")
    assert browser.find_element(By.ID, "panel-stack").is_displayed()
    assert not browser.find_element(By.ID, "panel-camera").is_displayed()
    stack = synthesis.synthesize_stack(read_lightfield(files["truth"]))
    white = viewer.white_level(read_lightfield(files["lf"]))
    plane = browser.execute_script("const c = document.querySelector('#stack canvas'); c.id = 'plane0'; return c.id")
    assert _corr(_pixels(browser, plane), _srgb(stack.data[0] / stack.camera.weights[0], white)) >= 0.99
    captions = [c.text for c in browser.find_elements(By.CSS_SELECTOR, "#stack figcaption")]
    assert [c.split(":")[0] for c in captions] == [f"plane {i}" for i in range(1, CAMERA.n_planes + 1)]
    browser.find_element(By.XPATH, "//button[@data-panel='camera']").click()
    _settle(browser)
    assert _state(browser)["panel"] == "camera"
    header = browser.find_element(By.ID, "header").get_attribute("textContent")
    assert '"made": "test_viewer"' in header and str(CAMERA.focal_length) in header
    # The readable facts are those of `focalstack info` for each file, under its role.
    titles = [h.text for h in browser.find_elements(By.CSS_SELECTOR, "#facts h3")]
    assert titles == [f"light field 1 of 2: {files['lf']}", f"truth: {files['truth']}", f"focal stack: {files['stack']}"]
    items = [li.text for li in browser.find_elements(By.CSS_SELECTOR, "#facts ul")[0].find_elements(By.TAG_NAME, "li")]
    lf = read_lightfield(files["lf"])
    assert items == describe_lines(summary(str(files["lf"]), lf), lf) and not any("{" in line for line in items)


@pytest.mark.slow
def test_refocus_frame_rate_at_the_demo_size(browser, tmp_path):
    """Frames per second at full aperture with three panes on the demo's camera (151 px, 11 x 11 views).

    Printed, not asserted beyond a sanity bound: speed is `make bench`'s (bench/viewer.py) to report.
    """
    from focalstack.scenes import load_scene

    camera = load_scene("disks", resolution=151, views=11).camera
    truth = planar_lightfield(camera, 0.6, margin=10)
    noisy = LightField(truth.data * (1 + 0.02 * np.random.default_rng(1).standard_normal(truth.data.shape)), camera, 10)
    write_lightfield(tmp_path / "truth.exr", truth)
    write_lightfield(tmp_path / "rec.exr", noisy)
    assert main(["view", str(tmp_path / "rec.exr"), "--truth", str(tmp_path / "truth.exr"), "-o", str(tmp_path / "page")]) == 0
    _open(browser, tmp_path / "page", "aperture=1")
    result = browser.execute_async_script("window.focalstackViewer.benchmark(30).then(arguments[arguments.length - 1])")
    print(f"demo size, full aperture, 3 panes: {result['fps']:.1f} frames/s ({result['renderer']}, "
          f"{result['draw_ms']:.1f} ms per draw)")
    assert result["frames"] == 30 and result["fps"] > 0.5


def test_refocus_frame_rate(browser, files):
    _open(browser, files["page"], "depth=1")
    result = browser.execute_async_script("window.focalstackViewer.benchmark(20).then(arguments[arguments.length - 1])")
    print(f"refocusing: {result['fps']:.1f} frames/s, {result['draw_ms']:.1f} ms per draw "
          f"({CAMERA.resolution[1]} px, {CAMERA.views[0]} x {CAMERA.views[1]} views, 3 panels)")
    assert result["frames"] == 20 and result["fps"] > 1
    assert _state(browser)["depth"] == pytest.approx(viewer.depth_range(read_lightfield(files["lf"]))[1], rel=1e-4)


# ---------------------------------------------------------------------- where the page opens, readouts
def test_best_focus_depth_is_where_the_scene_is():
    for depth in (0.7, 1.6):
        estimate = products.depth_map(planar_lightfield(CAMERA, depth, margin=8), depths=viewer.SWEEP_DEPTHS)
        found = viewer.best_focus_depth(estimate, low_confidence=viewer.LOW_CONFIDENCE)
        assert _disparity(found, depth) < 0.25
    flat = LightField(np.full((*CAMERA.views, 48, 64), 0.5), CAMERA, 0)  # nothing to focus on: the middle of the sweep
    estimate = products.depth_map(flat, depths=viewer.SWEEP_DEPTHS)
    middle = estimate.sweep_depths[viewer.SWEEP_DEPTHS // 2]
    assert viewer.best_focus_depth(estimate, low_confidence=viewer.LOW_CONFIDENCE) == middle


def _disparity(z_a: float, z_b: float) -> float:
    """|difference| of the disparities [px per view step] of two object distances."""
    shear = products.shear_of_depth(CAMERA, [z_a, z_b])
    return float(abs(shear[0] - shear[1]) * CAMERA.du / CAMERA.pixel_pitch)


def test_opens_where_the_scene_is_in_focus(browser, files, tmp_path, capsys):
    _open(browser, files["page"])  # no fragment: the data's opening depth
    found = _state(browser)["depth"]
    assert min(_disparity(found, NEAR_Z), _disparity(found, FAR_Z)) < 0.25
    assert main(["view", str(files["lf"]), "--depth", "0.9", "-o", str(tmp_path / "page")]) == 0
    _open(browser, tmp_path / "page")
    assert _state(browser)["depth"] == pytest.approx(0.9)
    capsys.readouterr()
    near, far = viewer.depth_range(read_lightfield(files["lf"]))
    err = _refusal(["view", str(files["lf"]), "--depth", "50", "-o", str(tmp_path / "other")], capsys)
    assert "--depth 50 m is outside" in err and f"{far:.4g}" in err and not (tmp_path / "other").exists()


def test_refocusing_error_readout_and_curve(browser, files):
    from selenium.webdriver.common.by import By

    _open(browser, files["page"], "depth=1.3&panel=curve")
    scored = score_lightfield(read_lightfield(files["lf"]), read_lightfield(files["truth"]))
    depths = np.array([r["depth"] for r in scored["re"]])
    order = np.argsort(1 / depths)
    expected = np.interp(1 / 1.3, 1 / depths[order], np.array([r["re"] for r in scored["re"]])[order])
    text = browser.find_element(By.ID, "re-value").text
    assert text.startswith("refocusing error at 1300.0 mm: ")
    assert float(text.split(": ")[1].split()[0]) == pytest.approx(expected, abs=1e-4)
    assert f"max {scored['max_re']:.4f}" in text
    assert browser.find_element(By.ID, "curve-x").text.startswith("focus depth [mm]")
    assert browser.find_element(By.ID, "curve-y").text.startswith("refocusing error")
    curve = _pixels(browser, "curve")
    assert curve.std() > 5  # drawn


# ---------------------------------------------------------------------- robustness: a lost GPU context
def test_a_lost_webgl_context_falls_back_to_the_cpu(browser, files):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    _open(browser, files["page"], "depth=0.6&u=0&v=0&aperture=1")
    browser.execute_script("document.getElementById('main').getContext('webgl2')"
                           ".getExtension('WEBGL_lose_context').loseContext()")
    WebDriverWait(browser, 30).until(
        lambda d: d.execute_script("return window.focalstackViewer.renderer()") == "2D canvas (CPU)")
    _settle(browser)
    assert "The WebGL context was lost" in browser.find_element(By.ID, "notice").text
    rec = read_lightfield(files["lf"])
    expected = _srgb(products.refocus(rec, object_distance=0.6), viewer.white_level(rec))
    assert _corr(_pane(_pixels(browser), 0), expected) >= 0.99


# ---------------------------------------------------------------------- several reconstructions
def test_switch_between_reconstructions(browser, files):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import Select

    _open(browser, files["page"], "depth=0.6&u=0&v=0&aperture=1")
    white = viewer.white_level(read_lightfield(files["lf"]))
    blurred, truth = read_lightfield(files["lf2"]), read_lightfield(files["truth"])
    Select(browser.find_element(By.ID, "lightfield")).select_by_index(1)
    _settle(browser)
    assert _state(browser)["lf"] == 1
    canvas = _pixels(browser)
    assert _corr(_pane(canvas, 0), _srgb(products.refocus(blurred, object_distance=0.6), white)) >= 0.99
    assert _corr(_pane(canvas, 1), _srgb(products.refocus(truth, object_distance=0.6), white)) >= 0.99
    max_re = score_lightfield(blurred, truth)["max_re"]
    assert f"max {max_re:.4f}" in browser.find_element(By.ID, "re-value").text
    _open(browser, files["page"], "depth=0.6&lf=1")  # the choice lives in the fragment
    assert Select(browser.find_element(By.ID, "lightfield")).first_selected_option.text == f"2: {files['lf2']}"


def test_view_refuses_light_fields_of_different_cameras(files, tmp_path, capsys):
    other = tmp_path / "other.exr"
    write_lightfield(other, two_planes(make_camera(views=(5, 5), resolution=(48, 64)), margin=4))
    err = _refusal(["view", str(files["lf"]), str(other), "-o", str(tmp_path / "page")], capsys)
    assert f"{other} does not match {files['lf']}" in err and not (tmp_path / "page").exists()


# ---------------------------------------------------------------------- depth overlay and its confidence
@pytest.fixture(scope="module")
def flat_page(tmp_path_factory):
    """The two planes with a constant band across the top half (rows 0-23 of the field of view): no texture there."""
    folder = tmp_path_factory.mktemp("flat")
    lf = two_planes(CAMERA, margin=12)
    data = lf.data.copy()
    data[:, :, : 12 + 24] = 0.8 * CAMERA.open_cells[..., None, None]
    write_lightfield(folder / "flat.exr", LightField(data, CAMERA, 12))
    assert main(["view", str(folder / "flat.exr"), "-o", str(folder / "page")]) == 0
    return folder / "page"


def _rgba(driver, element_id: str) -> np.ndarray:
    from PIL import Image

    url = driver.execute_script(f"return document.getElementById('{element_id}').toDataURL('image/png')")
    return np.asarray(Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("RGBA"), dtype=float)


def test_depth_overlay_colours_depth_and_hatches_low_confidence(browser, flat_page):
    import matplotlib
    from selenium.webdriver.common.by import By

    _open(browser, flat_page, "depth=1")
    assert not browser.find_element(By.ID, "legend").is_displayed()
    assert np.all(_rgba(browser, "overlay-canvas")[..., 3] == 0)  # off: nothing over the image
    browser.find_element(By.ID, "overlay").click()
    _settle(browser)
    assert _state(browser)["overlay"] == 1 and browser.find_element(By.ID, "legend").is_displayed()
    overlay = _rgba(browser, "overlay-canvas")
    near, far = viewer.depth_range(read_lightfield(flat_page.parent / "flat.exr"))

    def colour(z):  # matplotlib's viridis, near objects bright (1/z mapped onto [0, 1])
        return np.array(matplotlib.colormaps["viridis"]((1 / z - 1 / far) / (1 / near - 1 / far))[:3]) * 255

    for columns, z in ((slice(4, 24), NEAR_Z), (slice(40, 60), FAR_Z)):
        block = overlay[30:44, columns]
        assert np.all(block[..., 3] > 150)  # opaque enough to read
        assert np.abs(np.median(block[..., :3], axis=(0, 1)) - colour(z)).max() < 24
    band = overlay[2:10, 4:60]
    y, x = np.mgrid[2:10, 4:60]
    hatched = (x + y) % 4 < 2
    assert np.all(band[hatched][:, 3] > 150) and np.all(band[~hatched][:, 3] == 0)
    assert np.ptp(band[hatched][:, :3]) < 2  # grey


def test_click_on_a_textureless_region_keeps_the_focus_and_says_why(browser, flat_page):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    _open(browser, flat_page, "depth=1&aperture=1")
    canvas = browser.find_element(By.ID, "main")
    scale = _scale(browser)
    ActionChains(browser).move_to_element_with_offset(canvas, int(30.5 * scale - canvas.size["width"] / 2),
                                                      int(5.5 * scale - canvas.size["height"] / 2)).click().perform()
    _settle(browser)
    assert _state(browser)["depth"] == pytest.approx(1.0)
    assert "no texture to match at (30, 5)" in browser.find_element(By.ID, "focus-note").text


# ---------------------------------------------------------------------- EPI, zoom and pan, export
def test_epi_along_a_line_matches_the_views(browser, files):
    from scipy.ndimage import map_coordinates
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    _open(browser, files["page"], "depth=1&panel=epi&epi=2,20,60,26")
    rec = read_lightfield(files["lf"])
    q = int(np.argmin(np.abs(CAMERA.v_coords)))
    columns = [p for p in np.argsort(CAMERA.u_coords) if CAMERA.open_cells[q, p]]
    n = round(np.hypot(58, 6)) + 1
    xs, ys = np.linspace(2, 60, n) + rec.margin, np.linspace(20, 26, n) + rec.margin
    expected = np.array([map_coordinates(rec.data[q, p], [ys, xs], order=1, mode="constant") for p in columns])
    epi = _pixels(browser, "epi")
    assert epi.shape == expected.shape
    assert _corr(epi, _srgb(expected, viewer.white_level(rec))) >= 0.99
    assert "one row per view of the central row" in browser.find_element(By.ID, "epi-caption").text

    canvas = browser.find_element(By.ID, "main")
    scale = _scale(browser)
    at = lambda x, y: (int((x + 0.5) * scale - canvas.size["width"] / 2), int((y + 0.5) * scale - canvas.size["height"] / 2))
    ActionChains(browser).key_down(Keys.SHIFT).move_to_element_with_offset(canvas, *at(10, 10)).click_and_hold() \
        .move_to_element_with_offset(canvas, *at(40, 30)).release().key_up(Keys.SHIFT).perform()
    _settle(browser)
    line = [float(x) for x in _state(browser)["epi"].split(",")]
    assert np.allclose(line, [10.5, 10.5, 40.5, 30.5], atol=1.0)
    assert _state(browser)["panel"] == "epi" and _state(browser)["u"] == 0  # drawing a line does not move the view


def test_zoom_and_pan_keep_click_to_focus(browser, files):
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By

    _open(browser, files["page"], "depth=1&aperture=1&zoom=6")
    canvas, port = browser.find_element(By.ID, "main"), browser.find_element(By.ID, "viewport")
    width = browser.execute_script("return document.getElementById('main').width")
    assert canvas.size["width"] == pytest.approx(width * 2 * 6, abs=1)  # 2 screen pixels per image pixel at zoom 1
    browser.execute_script("const s = document.getElementById('stage'), r = s.getBoundingClientRect();"
                           "s.dispatchEvent(new WheelEvent('wheel', {deltaY: -100, clientX: r.left + 10, clientY: r.top + 10,"
                           " bubbles: true, cancelable: true}));")
    _settle(browser)
    assert _state(browser)["zoom"] == pytest.approx(7.5)
    browser.execute_script("document.getElementById('viewport').scrollLeft = 300")
    rect = browser.execute_script("return document.getElementById('main').getBoundingClientRect().toJSON()")
    view = browser.execute_script("return document.getElementById('viewport').getBoundingClientRect().toJSON()")
    scale = rect["width"] / width
    x, y = rect["left"] + 52.5 * scale, rect["top"] + 24.5 * scale  # the far plane, pane 0
    ActionChains(browser).move_to_element_with_offset(port, int(x - view["left"] - view["width"] / 2),
                                                      int(y - view["top"] - view["height"] / 2)).click().perform()
    _settle(browser)
    assert _disparity(_state(browser)["depth"], FAR_Z) < 0.25


def test_png_export_is_the_view_as_shown(browser, files):
    from PIL import Image
    from selenium.webdriver.common.by import By

    _open(browser, files["page"], "depth=0.6&aperture=1")
    browser.execute_script("window.saved = null; HTMLAnchorElement.prototype.click = function () {"
                           " window.saved = {href: this.href, download: this.download}; };")
    browser.find_element(By.ID, "save").click()
    saved = browser.execute_script("return window.saved")
    assert saved["download"] == "rec_600.0mm_aperture100.png"
    image = np.asarray(Image.open(io.BytesIO(base64.b64decode(saved["href"].split(",", 1)[1]))).convert("L"), dtype=float)
    assert np.array_equal(image, _pixels(browser))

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
from test_products import make_camera, texture

from focalstack.cli import main
from focalstack.files import LightField, read_lightfield, write_lightfield, write_stack
from focalstack.lightfield import products, synthesis, viewer

CHROMIUM, CHROMEDRIVER = "/usr/bin/chromium", "/usr/bin/chromedriver"
CAMERA = make_camera(views=(7, 7), resolution=(48, 64))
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
    paths = {"lf": folder / "rec.exr", "truth": folder / "truth.exr", "stack": folder / "stack.exr"}
    write_lightfield(paths["lf"], noisy)
    write_lightfield(paths["truth"], truth)
    write_stack(paths["stack"], synthesis.synthesize_stack(truth))
    assert main(["view", str(paths["lf"]), "--truth", str(paths["truth"]), "--stack", str(paths["stack"]),
                 "-o", str(folder / "page")]) == 0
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
    assert data["header"]["provenance"] == {"made": "test_viewer"}
    # The 8-bit square-root code keeps every sample within half a code step of its value.
    views = lf.data[CAMERA.open_cells]
    decoded = viewer.decode(data["lightfield"], views.shape)
    lo, span = data["lightfield"]["lo"], data["lightfield"]["hi"] - data["lightfield"]["lo"]
    t = np.sqrt((views - lo) / span)  # x = lo + t^2 span, t rounded to 1/255: |dx| <= (2 t / 510 + 1 / 510^2) span
    assert np.all(np.abs(decoded - views) <= (t / 255 + 1 / 510**2) * span * (1 + 1e-6) + 1e-7)
    assert len(data["score"]["re"]) > 3 and len(data["stack"]["weights"]) == CAMERA.n_planes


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
    return {k: (v[0] if k == "panel" else float(v[0])) for k, v in query.items()}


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


@pytest.mark.parametrize("name", STATES)
def test_canvas_matches_refocus_and_views(browser, files, name):
    fragment, wrong = STATES[name]
    _open(browser, files["page"], fragment)
    state = _state(browser)
    for key, value in parse_qs(fragment).items():
        assert state[key] == pytest.approx(float(value[0]))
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


def test_panels_stack_and_header(browser, files):
    from selenium.webdriver.common.by import By

    _open(browser, files["page"], "depth=1&panel=stack")
    assert browser.find_element(By.ID, "panel-stack").is_displayed()
    assert not browser.find_element(By.ID, "panel-camera").is_displayed()
    stack = synthesis.synthesize_stack(read_lightfield(files["truth"]))
    white = viewer.white_level(read_lightfield(files["lf"]))
    plane = browser.execute_script("const c = document.querySelector('#stack canvas'); c.id = 'plane0'; return c.id")
    assert _corr(_pixels(browser, plane), _srgb(stack.data[0] / stack.camera.weights[0], white)) >= 0.99
    browser.find_element(By.XPATH, "//button[@data-panel='camera']").click()
    _settle(browser)
    assert _state(browser)["panel"] == "camera"
    header = browser.find_element(By.ID, "header").text
    assert '"made": "test_viewer"' in header and str(CAMERA.focal_length) in header


def test_refocus_frame_rate(browser, files):
    _open(browser, files["page"], "depth=1")
    result = browser.execute_async_script("window.focalstackViewer.benchmark(20).then(arguments[arguments.length - 1])")
    print(f"refocusing: {result['fps']:.1f} frames/s, {result['draw_ms']:.1f} ms per draw "
          f"({CAMERA.resolution[1]} px, {CAMERA.views[0]} x {CAMERA.views[1]} views, 3 panels)")
    assert result["frames"] == 20 and result["fps"] > 1
    assert _state(browser)["depth"] == pytest.approx(viewer.depth_range(read_lightfield(files["lf"]))[1], rel=1e-4)

"""Helpers of the browser tests: waiting on the page and clicking it."""

#: Debian's Chromium (never a downloaded browser), headless: WebGL2 and WebGPU on SwiftShader.
CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--enable-unsafe-swiftshader", "--use-angle=swiftshader",
        "--enable-unsafe-webgpu", "--disable-background-networking",
        "--disable-component-update", "--disable-sync", "--no-first-run"]  # fmt: skip


def wait_for(page, expression, timeout=30.0):
    page.wait_for_function(expression, timeout=timeout * 1000)


def click_canvas_centre(page):
    box = page.locator("#view").bounding_box()
    page.mouse.click(box["x"] + box["width"] * 0.55, box["y"] + box["height"] * 0.6)

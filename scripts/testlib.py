"""What the Python checks share: a pass/fail counter (`check`, `finish`) and headless Chromium
over WebDriver (`chrome`; Debian's chromium and chromedriver, so nothing is downloaded)."""
import sys

counts = {"passed": 0, "failed": 0}


def check(cond, what):
    """Count and print one check; returns `cond`."""
    if cond:
        counts["passed"] += 1
        print(f"  ok    {what}")
    else:
        counts["failed"] += 1
        print(f"  FAIL  {what}")
    return cond


def finish(name):
    """Print the tally and exit non-zero if any check failed."""
    print(f"{name}: {counts['passed']} passed, {counts['failed']} failed")
    sys.exit(1 if counts["failed"] else 0)


def chrome():
    """Headless Chromium 1600 x 1300 with WebGL2 on SwiftShader (software GL: CI has no GPU)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    for a in ["--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1600,1300", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]:
        opts.add_argument(a)
    opts.binary_location = "/usr/bin/chromium"
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)

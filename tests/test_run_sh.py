"""``tools/run.sh``'s set-up check for libusb, run by bash exactly as the script defines it (the script itself
is not run here: it would reinstall the virtual environment)."""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

import pytest

RUN_SH = Path(__file__).resolve().parents[1] / "tools" / "run.sh"


def _function(name: str) -> str:
    """The text of shell function ``name`` as ``tools/run.sh`` defines it."""
    found = re.search(rf"^{name}\(\) \{{\n.*?^\}}\n", RUN_SH.read_text(), re.S | re.M)
    assert found, f"tools/run.sh defines no function {name}()"
    return found.group(0)


def _have_libusb(tmp_path: Path, listing: str | None) -> int:
    """Exit status of the script's ``have_libusb`` under ``set -euo pipefail``, with an ``ldconfig`` on PATH that
    writes ``listing`` (a real producer: ``cat`` of a file, killed by SIGPIPE when its reader quits early) or
    fails (``listing`` None)."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "ldconfig"
    if listing is None:
        fake.write_text("#!/bin/sh\nexit 1\n")
    else:
        (tmp_path / "listing.txt").write_text(listing)
        fake.write_text(f"#!/bin/sh\nexec cat '{tmp_path / 'listing.txt'}'\n")
    fake.chmod(0o755)
    script = f"set -euo pipefail\n{_function('have_libusb')}have_libusb\n"
    env = {**os.environ, "PATH": f"{bin_dir}:{os.environ['PATH']}"}
    return subprocess.run(["bash", "-c", script], env=env, timeout=30).returncode


def _listing(with_libusb: bool) -> str:
    """An ``ldconfig -p`` listing of a machine with many libraries: libusb (if any) near the top, then far more
    than a pipe's buffer (64 KiB) of other entries."""
    head = "20002 libs found in cache `/etc/ld.so.cache'\n"
    usb = "\tlibusb-1.0.so.0 (libc6,x86-64) => /lib/x86_64-linux-gnu/libusb-1.0.so.0\n" if with_libusb else ""
    rest = "".join(f"\tlibfiller{i}.so.1 (libc6,x86-64) => /usr/lib/x86_64-linux-gnu/libfiller{i}.so.1\n"
                   for i in range(20000))
    return head + usb + rest


def test_libusb_found_in_a_long_listing_under_pipefail(tmp_path):
    """Installed: the check says so however long the listing (a second run of the set-up does not touch apt)."""
    assert _have_libusb(tmp_path, _listing(with_libusb=True)) == 0


@pytest.mark.parametrize("listing", ["absent", "ldconfig fails"])
def test_libusb_missing_is_reported(tmp_path, listing):
    assert _have_libusb(tmp_path, _listing(with_libusb=False) if listing == "absent" else None) == 1


def test_libusb_is_installed_only_when_the_check_fails():
    text = RUN_SH.read_text()
    block = re.search(r"^if ! have_libusb; then\n(.*?)^fi\n", text, re.S | re.M)
    assert block and "apt-get install -y -qq libusb-1.0-0" in block.group(1)
    assert "libusb-1.0-0" not in text.replace(block.group(0), "").replace("(libusb-1.0-0, via apt)", "")
    code = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
    assert not re.search(r"ldconfig[^\n]*\|\s*grep", code)  # no early-quitting reader on ldconfig's pipe

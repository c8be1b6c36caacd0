"""Release files as ROS tools read them: the version in one place (package.xml), LICENSE, CHANGELOG.rst, URLs."""

from __future__ import annotations

import hashlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from catkin_pkg.changelog import get_changelog_from_path
from catkin_pkg.package import parse_package

import altitude_lqg

ROOT = Path(__file__).resolve().parent.parent
# sha256 of the Apache License 2.0 text as the ASF publishes it (LICENSE-2.0.txt; Debian's common-licenses copy)
APACHE_2_SHA256 = "cfc7749b96f63bd31c3c42b5c471bf756814053e847c10f3eb003417bc523d30"

pytestmark = pytest.mark.smoke


def _setup_version(root: Path) -> str:
    out = subprocess.run(
        [sys.executable, "setup.py", "--version"], cwd=root, capture_output=True, text=True, timeout=120, check=True
    )
    return out.stdout.strip().splitlines()[-1]


def test_version_lives_in_package_xml_only(tmp_path: Path) -> None:
    pkg = parse_package(str(ROOT / "package.xml"))
    assert _setup_version(ROOT) == pkg.version == altitude_lqg.__version__
    # a release bumps package.xml alone (catkin_prepare_release / bloom): setup.py and the package follow it
    copy = tmp_path / "src"
    copy.mkdir()
    for name in ("setup.py", "setup.cfg", "LICENSE", "CHANGELOG.rst", "resource"):
        (shutil.copytree if (ROOT / name).is_dir() else shutil.copy2)(ROOT / name, copy / name)
    shutil.copytree(ROOT / "altitude_lqg", copy / "altitude_lqg", ignore=shutil.ignore_patterns("__pycache__"))
    text = (ROOT / "package.xml").read_text().replace(f"<version>{pkg.version}</version>", "<version>9.8.7</version>")
    (copy / "package.xml").write_text(text)
    assert _setup_version(copy) == "9.8.7"
    code = "import altitude_lqg; print(altitude_lqg.__version__)"
    out = subprocess.run([sys.executable, "-c", code], cwd=copy, capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "9.8.7"
    for path in (ROOT / "setup.py", ROOT / "altitude_lqg" / "__init__.py"):
        assert f'"{pkg.version}"' not in path.read_text(), f"{path.name} states the version itself"


def test_licence_file_is_the_apache_2_text_package_xml_names() -> None:
    pkg = parse_package(str(ROOT / "package.xml"))
    assert [str(lic) for lic in pkg.licenses] == ["Apache-2.0"]
    assert pkg.licenses[0].file == "LICENSE"
    text = (ROOT / "LICENSE").read_bytes()
    assert hashlib.sha256(text).hexdigest() == APACHE_2_SHA256, "LICENSE is not the full Apache-2.0 text"
    assert 'license="Apache-2.0"' in (ROOT / "setup.py").read_text()


def test_changelog_has_an_entry_for_the_version() -> None:
    pkg = parse_package(str(ROOT / "package.xml"))
    changelog = get_changelog_from_path(str(ROOT / "CHANGELOG.rst"), pkg.name)
    assert changelog is not None, "CHANGELOG.rst does not parse as a ROS changelog"
    versions = {v: items for v, _date, items in changelog.foreach_version()}
    assert versions.get(pkg.version), versions
    assert (ROOT / "CHANGELOG.rst").read_text().startswith("^^^^")  # the catkin_generate_changelog layout


def test_package_xml_has_urls_and_setup_follows() -> None:
    pkg = parse_package(str(ROOT / "package.xml"))
    pkg.validate()
    urls = {u.type: u.url for u in pkg.urls}
    assert set(urls) == {"website", "repository", "bugtracker"}, urls
    assert all(u.startswith("https://") for u in urls.values()), urls
    out = subprocess.run(
        [sys.executable, "setup.py", "--url"], cwd=ROOT, capture_output=True, text=True, timeout=120, check=True
    )
    assert out.stdout.strip().splitlines()[-1] == urls["website"]

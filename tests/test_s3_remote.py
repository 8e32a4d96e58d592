"""S3-compatible artifact storage: a DVC remote on a local S3 server, push, pull into a clone.

The server is moto's (``moto[server]``, :class:`moto.server.ThreadedMotoServer`) on 127.0.0.1
and a free port, in this process; DVC talks to it through ``dvc-s3`` exactly as to any
S3-compatible store: ``dvc remote add -d s3 s3://BUCKET/PREFIX`` and ``dvc remote modify s3
endpointurl http://127.0.0.1:PORT``, committed; the credentials stay out of git, here in the
standard ``AWS_ACCESS_KEY_ID`` / ``AWS_SECRET_ACCESS_KEY`` variables (``dvc remote modify
--local`` is the other documented way). A tiny repository made here tracks a file and a
one-stage pipeline's output;
``dvc push`` uploads them, and a fresh ``git clone`` gets byte-identical data with ``dvc pull``
(after which ``dvc status`` is clean).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("dvc_s3", reason="dvc-s3 not installed (pip install -e '.[dev]')")
moto_server = pytest.importorskip("moto.server", reason="moto[server] not installed")

BIN = Path(sys.executable).parent
BUCKET = "pph-artifacts"
KEY_ID, SECRET = "testing", "testing"  # moto accepts any credentials


def sh(*args: str, cwd: Path, timeout: int = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}",
           "DVC_NO_ANALYTICS": "1", "AWS_EC2_METADATA_DISABLED": "true",
           "AWS_ACCESS_KEY_ID": KEY_ID, "AWS_SECRET_ACCESS_KEY": SECRET}
    for name in ("AWS_PROFILE", "AWS_SESSION_TOKEN", "PYTHONPATH"):
        env.pop(name, None)
    res = subprocess.run(list(args), cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=timeout)
    assert res.returncode == 0, (
        f"{' '.join(args)} failed:\n{res.stdout[-2000:]}\n{res.stderr[-2000:]}"
    )
    return res


def git(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return sh("git", "-c", "user.name=ci", "-c", "user.email=ci@localhost", *args, cwd=cwd)


def dvc(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return sh(sys.executable, "-m", "dvc", *args, cwd=cwd)


@pytest.fixture
def s3_endpoint():
    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    url = f"http://{host}:{port}"
    import boto3

    boto3.client("s3", endpoint_url=url, region_name="us-east-1", aws_access_key_id=KEY_ID,
                 aws_secret_access_key=SECRET).create_bucket(Bucket=BUCKET)
    try:
        yield url
    finally:
        server.stop()


def configure_s3_remote(repo: Path, url: str) -> None:
    """The documented set-up (README, "Storage"; docs/scaling.md)."""
    dvc("remote", "add", "-d", "-f", "s3", f"s3://{BUCKET}/pph", cwd=repo)
    dvc("remote", "modify", "s3", "endpointurl", url, cwd=repo)


def test_push_and_pull_through_an_s3_compatible_remote(s3_endpoint, tmp_path):
    repo = tmp_path / "repo"
    repo.mkdir()
    git("init", "-q", cwd=repo)
    dvc("init", "-q", cwd=repo)
    data = repo / "data"
    data.mkdir()
    payload = os.urandom(200_000) + bytes(range(256))
    (data / "blob.bin").write_bytes(payload)
    (repo / "make.py").write_text(
        "from pathlib import Path\n"
        "b = Path('data/blob.bin').read_bytes()\n"
        "Path('out').mkdir(exist_ok=True)\n"
        "Path('out/reversed.bin').write_bytes(b[::-1])\n"
        "Path('out/size.txt').write_text(str(len(b)))\n"
    )
    (repo / "dvc.yaml").write_text(
        "stages:\n  make:\n    cmd: python make.py\n    deps: [make.py, data/blob.bin]\n"
        "    outs: [out]\n"
    )
    dvc("add", "-q", "data/blob.bin", cwd=repo)
    dvc("repro", "-q", cwd=repo)
    configure_s3_remote(repo, s3_endpoint)
    git("add", "-A", cwd=repo)
    git("commit", "-qm", "tiny dvc repo", cwd=repo)
    dvc("push", cwd=repo)

    import boto3

    s3 = boto3.client("s3", endpoint_url=s3_endpoint, region_name="us-east-1",
                      aws_access_key_id=KEY_ID, aws_secret_access_key=SECRET)
    keys = [o["Key"] for o in s3.list_objects_v2(Bucket=BUCKET).get("Contents", [])]
    assert keys and all(k.startswith("pph/") for k in keys)

    clone = tmp_path / "clone"
    git("clone", "-q", str(repo), str(clone), cwd=tmp_path)
    assert not (clone / "data" / "blob.bin").exists()
    dvc("pull", cwd=clone)
    assert (clone / "data" / "blob.bin").read_bytes() == payload
    for name in ("reversed.bin", "size.txt"):
        assert (clone / "out" / name).read_bytes() == (repo / "out" / name).read_bytes()
    assert (clone / "out" / "reversed.bin").read_bytes() == payload[::-1]
    status = dvc("status", cwd=clone)
    assert "up to date" in status.stdout, status.stdout

"""``sim.version.source_digest`` tells simulators apart by their source."""
import shutil
from pathlib import Path

import sim
from sim.version import source_digest


def test_digest_follows_every_byte_and_file_name(tmp_path):
    copy = tmp_path / "sim"
    shutil.copytree(Path(sim.__file__).parent, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert source_digest(copy) == source_digest()
    env = copy / "env.py"
    env.write_bytes(env.read_bytes() + b"\n")
    edited = source_digest(copy)
    assert edited != source_digest()
    (copy / "env.py").rename(copy / "env2.py")
    assert source_digest(copy) not in (edited, source_digest())

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from mjcf_builder.runtime import SceneIndex  # noqa: E402
from mjcf_builder.scene import compile_model  # noqa: E402
from roach_design.core.design import Design  # noqa: E402


class Sim:
    """A compiled scene with its index: the tests' handle on real physics."""

    def __init__(self, design: Design) -> None:
        self.design = design
        self.model = compile_model(design)
        self.data = mujoco.MjData(self.model)
        self.ix = SceneIndex(self.model)

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)

    def run(self, seconds: float) -> None:
        """Simulated time, whatever the time step."""
        self.step(round(seconds / self.model.opt.timestep))

    def robot_pos(self, robot: str) -> np.ndarray:
        a = self.ix.robots[robot].qpos
        return self.data.qpos[a:a + 3].copy()

    def robot_vel(self, robot: str) -> np.ndarray:
        """Velocity of the robot's centre of mass (not of its body frame origin)."""
        mujoco.mj_subtreeVel(self.model, self.data)
        return self.data.subtree_linvel[self.ix.robots[robot].body].copy()


@pytest.fixture
def make_sim():
    return Sim


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


PG_SECRET = "Hunter2-roach-secret"  # the password test_secrets looks for in every file a study writes


@pytest.fixture(scope="session")
def postgres_password_url(postgres_server):
    """A role that must give its password (scram-sha-256), owner of its own database."""

    run, port = postgres_server
    run(["psql", "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "-d", "roach", "-c",
         f"CREATE ROLE secretive LOGIN PASSWORD '{PG_SECRET}'"])
    run(["createdb", "-h", "127.0.0.1", "-p", str(port), "-U", "postgres", "-O", "secretive", "roach_secret"])
    return f"postgresql+psycopg://secretive:{PG_SECRET}@127.0.0.1:{port}/roach_secret"


@pytest.fixture(scope="session")
def postgres_url(postgres_server):
    return f"postgresql+psycopg://postgres@127.0.0.1:{postgres_server[1]}/roach"


@pytest.fixture(scope="session")
def postgres_server(tmp_path_factory):
    """A private PostgreSQL server (Debian's package) on 127.0.0.1 for the session: trust
    for the postgres user, a password for the role 'secretive'."""
    import glob
    import os
    import shutil
    import subprocess

    bins = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if not bins:
        pytest.skip("no PostgreSQL server binaries (Debian package 'postgresql'); .ci/run installs them")
    import tempfile
    from pathlib import Path

    bindir = os.path.dirname(bins[-1])
    root = Path(tempfile.mkdtemp(prefix="roach-pg-"))  # outside pytest's root-only tmp tree
    data, sock = root / "data", root / "sock"
    sock.mkdir()
    prefix: list[str] = []
    if os.geteuid() == 0:  # the server refuses to run as root
        if shutil.which("runuser") is None:
            pytest.skip("running as root without runuser: cannot start PostgreSQL as another user")
        prefix = ["runuser", "-u", "postgres", "--"]
        for p in (root, sock):
            shutil.chown(p, "postgres")
    port = _free_port()
    log = root / "server.log"
    try:
        subprocess.run([*prefix, f"{bindir}/initdb", "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8"],
                       check=True, capture_output=True)
        hba = data / "pg_hba.conf"
        rules = "host all secretive 127.0.0.1/32 scram-sha-256\n" + hba.read_text()
        subprocess.run([*prefix, "sh", "-c", f"cat > {hba}"], input=rules.encode(), check=True)
        subprocess.run([*prefix, f"{bindir}/pg_ctl", "-D", str(data), "-l", str(log), "-w", "-o",
                        f"-p {port} -k {sock} -c listen_addresses=127.0.0.1 -c max_connections=100", "start"],
                       check=True, capture_output=True, timeout=60)
        subprocess.run([*prefix, f"{bindir}/createdb", "-h", "127.0.0.1", "-p", str(port), "-U", "postgres",
                        "roach"], check=True, capture_output=True)
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired) as exc:
        detail = getattr(exc, "stderr", b"") or b""
        pytest.skip(f"could not start a local PostgreSQL server: {detail.decode(errors='replace')[:300]}")
    def run(cmd: list[str]) -> None:
        subprocess.run([*prefix, f"{bindir}/{cmd[0]}" if os.path.exists(f"{bindir}/{cmd[0]}") else cmd[0], *cmd[1:]],
                       check=True, capture_output=True)

    yield run, port
    subprocess.run([*prefix, f"{bindir}/pg_ctl", "-D", str(data), "-m", "fast", "stop"], capture_output=True)
    shutil.rmtree(root, ignore_errors=True)

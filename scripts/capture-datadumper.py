"""Records extra yarpdatadumper folders with real YARP 3.5 (golden data for tests/it/sessions.rs).

Run with the YARP python (`$CAREFUL_YARP_BIN/python scripts/capture-datadumper.py OUT_DIR`).
It starts an isolated yarpserver on loopback, one yarpdatadumper per case, sends a few
messages, stops everything it started and leaves the dumper folders in OUT_DIR:

- `mono/`:     --type image (default stamp mode): three 8x2 mono images with envelopes
  (pixel bytes: the first 16 bytes of an 8x2 RGB image with r 30x+k, g 100y+7, b 200-20x)
- `bgr/`:      --type image --txTime: three 8x2 bgr images with envelopes (the same bytes read as b g r)
- `noenv_tx/`: --txTime: three Bottles without envelope
- `noenv/`:    default mode: three Bottles without envelope
"""
import os
import random
import signal
import subprocess
import sys
import tempfile
import time

out = os.path.abspath(sys.argv[1])
os.makedirs(out, exist_ok=True)
bindir = os.path.dirname(sys.executable)
conf = tempfile.mkdtemp()
port = 10000 + random.randint(2000, 9000)
with open(os.path.join(conf, "yarp.conf"), "w") as f:
    f.write(f"127.0.0.1 {port} yarp\n")
env = dict(os.environ, YARP_CONFIG_HOME=conf, YARP_DATA_DIRS=conf)
os.environ.update(env)
procs = []


def start(args, cwd=None):
    # Own process group: the venv's launchers are python wrappers that spawn the real binary,
    # so stopping the group stops both.
    p = subprocess.Popen(
        args, cwd=cwd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    procs.append(p)
    return p


try:
    start([os.path.join(bindir, "yarpserver"), "--read", "--socket", str(port)])
    time.sleep(2.0)
    import yarp

    yarp.Network.init()
    cases = {
        "mono": ["--type", "image"],
        "bgr": ["--type", "image", "--txTime"],
        "noenv_tx": ["--txTime"],
        "noenv": [],
    }
    dumpers = {}
    for name, extra in cases.items():
        dumpers[name] = start([os.path.join(bindir, "yarpdatadumper"), "--name", "/" + name, "--overwrite"] + extra, cwd=out)
    time.sleep(3.0)
    mono = yarp.Port()
    mono.open("/src/mono")
    bgr = yarp.Port()
    bgr.open("/src/bgr")
    b1 = yarp.Port()
    b1.open("/src/b1")
    b2 = yarp.Port()
    b2.open("/src/b2")
    for src, dst in [("/src/mono", "/mono"), ("/src/bgr", "/bgr"), ("/src/b1", "/noenv_tx"), ("/src/b2", "/noenv")]:
        assert yarp.Network.connect(src, dst), (src, dst)
    time.sleep(1.0)
    keep = []
    for k in range(3):
        # The bindings give pixel access only on ImageRgb, so the bytes are written there and
        # FlexImages of the wanted code are laid over them with setExternal (kept alive).
        src = yarp.ImageRgb()
        src.resize(8, 2)
        for y in range(2):
            for x in range(8):
                p = src.pixel(x, y)
                p.r, p.g, p.b = 30 * x + k, 100 * y + 7, 200 - 20 * x
        keep.append(src)
        fm = yarp.FlexImage()
        fm.setPixelCode(yarp.VOCAB_PIXEL_MONO)
        fm.setExternal(src.getRawImage(), 8, 2)
        mono.setEnvelope(yarp.Stamp(300 + k, 1600000000 + 0.5 * k))
        mono.write(fm)
        fb = yarp.FlexImage()
        fb.setPixelCode(yarp.VOCAB_PIXEL_BGR)
        fb.setExternal(src.getRawImage(), 8, 2)
        bgr.setEnvelope(yarp.Stamp(400 + k, 1600000002 + 0.25 * k))
        bgr.write(fb)
        bt = yarp.Bottle()
        bt.fromString(f'{k} {0.1 * k} "no envelope" [ok]')
        b1.write(bt)
        b2.write(bt)
        time.sleep(0.1)
    time.sleep(1.0)
    for src, dst in [("/src/mono", "/mono"), ("/src/bgr", "/bgr"), ("/src/b1", "/noenv_tx"), ("/src/b2", "/noenv")]:
        yarp.Network.disconnect(src, dst)
    time.sleep(1.0)
    for name in cases:
        rpc = yarp.RpcClient()
        rpc.open(f"/ctl/{name}")
        yarp.Network.connect(f"/ctl/{name}", f"/{name}/rpc")
        cmd = yarp.Bottle()
        cmd.addString("quit")
        reply = yarp.Bottle()
        rpc.write(cmd, reply)
        rpc.close()
    for name, p in dumpers.items():
        p.wait(timeout=15)
    for p in (mono, bgr, b1, b2):
        p.close()
finally:
    for p in procs:
        try:
            os.killpg(p.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)

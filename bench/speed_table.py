#!/usr/bin/python3
"""The side-by-side speed table of issue 8 (docs/speed.md).

    /usr/bin/python3 bench/speed_table.py --bench BENCH_SPEED [--model M.rcvc]
        [--threads N] [--rounds R] [--json OUT.json]

Runs the C++ side (``bench_speed serve``, one long-lived process) and the
PyTorch side (this process) on the same frames and the same weights, taking
turns block by block (C++ block, PyTorch block, next round ...) so that a
change of load on the shared machine hits both sides alike.  Every figure is
a median over the timed repetitions of all rounds, after two untimed
repetitions per block.  Rows:

1. DepthNet forward at 320x96 (the shipped size), 640x192 and 1024x320 (--sizes),
   batch 1: ours (DepthModel::load, folded batch norm, the inference fast path with
   prepacked oneDNN convolutions; and the same with one oneDNN call per convolution,
   with LibTorch's own convolution choice, and with the fast path off) against
   Monodepth2's networks in PyTorch eager (``scripts/monodepth2_arch.py``,
   ``torch.no_grad()``) and, with --ort, ONNX Runtime on the same weights, with the
   parity (max |disp difference|, all four scales) first;
2. the achieved GFLOP/s of one large 3x3 convolution (the roofline) and of
   the forward (every convolution's 2*Cin*Cout*k*k*Ho*Wo, counted with hooks
   on the PyTorch model), as a fraction of it; then ``DepthModel::infer`` of an
   rgb8 frame at a camera's own size (1242x375, 1936x1216: the area resize to the
   model's size included) against PyTorch eager doing the same resize (the same
   area weights as gathers and sums) and the forward;
3. deformable convolution: ours against torchvision.ops.deform_conv2d, at
   OffsetNet's shapes for 320x96 and 640x192 (batch 4, 64 channels at 1/4
   resolution, 8 deformable groups), forward and forward+backward;
4. VDA forward+backward: the reference (an [n, cells] table) at the largest n
   it takes within a few seconds, the fast loss at that n and at 640x192; one
   process per measurement so that its peak resident set (VmHWM) is its own;
5. one Trainer::step (DFA + VDA, batch 4 at 320x96, random init).

The output's first line names the CPU it ran on: lscpu's model name and the ISA
oneDNN dispatches to (from one tiny oneDNN step with ONEDNN_VERBOSE=1; a
DNNL_MAX_CPU_ISA / ONEDNN_MAX_CPU_ISA in the environment is named beside it).
"""

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections import OrderedDict

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(ROOT, "scripts"))

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torchvision.ops  # noqa: E402

import monodepth2_arch as arch  # noqa: E402
from rcvc_checkpoint import read_checkpoint, write_checkpoint  # noqa: E402

SIZES = [(320, 96), (640, 192), (1024, 320)]  # 320x96: the shipped models
CAMERAS = [(1242, 375), (1936, 1216)]  # KITTI's camera, a 2.3 Mpx industrial camera
N_FRAMES = 4
VDA_FULL_N = 640 * 192
ROOF = (256, 256, 48, 160, 3)  # Cin, Cout, H, W, k of the roofline convolution


def median(v):
    return statistics.median(v)


class Cpp:
    """``bench_speed serve``: one command a line, one JSON line back."""

    def __init__(self, binary, threads, env=None, args=()):
        self.p = subprocess.Popen([binary, "serve", "--threads", str(threads)] + list(args),
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  text=True, bufsize=1,
                                  env=dict(os.environ, **env) if env else None)
        self.ready = self._read()

    def _read(self):
        line = self.p.stdout.readline()
        if not line:
            raise RuntimeError("bench_speed exited (status %s)" % self.p.wait())
        r = json.loads(line)
        if "error" in r:
            raise RuntimeError("bench_speed: %s" % r["error"])
        return r

    def __call__(self, *words):
        self.p.stdin.write(" ".join(str(w) for w in words) + "\n")
        self.p.stdin.flush()
        return self._read()

    def close(self):
        try:
            self.p.stdin.write("quit\n")
            self.p.stdin.close()
        except OSError:
            pass
        self.p.wait()


class Ort(Cpp):
    """ONNX Runtime (CPU) through ``node bench/ort_serve.js``: the same line protocol."""

    def __init__(self, ort_dir, threads):
        env = dict(os.environ, RCVC_ORT_DIR=ort_dir)
        self.p = subprocess.Popen(["node", os.path.join(HERE, "ort_serve.js")],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  text=True, bufsize=1, env=env)
        self.ready = self._read()
        self.threads = threads
        with open(os.path.join(ort_dir, "node_modules", "onnxruntime-node",
                               "package.json")) as f:
            self.version = json.load(f)["version"]


class DispNet(nn.Module):
    """DepthNet with the four disparities as a tuple: what the ONNX export traces."""

    def __init__(self, enc, dec):
        super().__init__()
        self.enc, self.dec = enc, dec

    def forward(self, x):
        out = self.dec(self.enc(x))
        return tuple(out[("disp", s)] for s in range(4))


def ort_prepare(ort, enc, dec, x, ref, w, h, tmp):
    """Exports the network at w x h (opset 13, fixed shape), loads it, checks parity."""
    key = "%dx%d" % (w, h)
    onnx_path = os.path.join(tmp, "depthnet_%s.onnx" % key)
    with torch.no_grad():
        # The wrapper in eval mode: export restores the wrapper's mode afterwards, and a
        # wrapper left in train mode would put enc and dec in train mode too (batch norm
        # would then update its statistics on every later forward).
        torch.onnx.export(DispNet(enc, dec).eval(), torch.zeros(1, 3, h, w), onnx_path,
                          opset_version=13, input_names=["image"],
                          output_names=["disp_%d" % s for s in range(4)])
    if enc.training or dec.training:
        raise RuntimeError("the ONNX export left the PyTorch model in train mode")
    ort("load", key, onnx_path, ort.threads)
    frames_bin = os.path.join(tmp, "frames_%s.bin" % key)
    x.numpy().astype(np.float32).tofile(frames_bin)
    ort("frames", key, frames_bin, x.shape[0], w, h)
    out_bin = os.path.join(tmp, "ort_%s.bin" % key)
    ort("parity", key, out_bin)
    got, at, worst = np.fromfile(out_bin, np.float32), 0, 0.0
    for i in range(x.shape[0]):
        for s in range(4):
            r = ref[s][i].numpy().ravel()
            worst = max(worst, float(np.abs(got[at:at + r.size] - r).max()))
            at += r.size
    if at != got.size:
        raise RuntimeError("ONNX Runtime parity: %d values, expected %d" % (got.size, at))
    return key, worst


def time_ms(reps, f, warmup=2):
    for i in range(warmup):
        f(i)
    out = []
    for i in range(reps):
        t0 = time.perf_counter()
        f(i)
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def make_frames(w, h, n, seed):
    """Smooth structure, edges and noise, like road images; [n, 3, h, w] in [0, 1]."""
    g = torch.Generator().manual_seed(seed)
    low = torch.rand(n, 3, h // 16, w // 16, generator=g)
    img = torch.nn.functional.interpolate(low, size=(h, w), mode="bilinear",
                                          align_corners=False)
    yy = torch.linspace(0, 1, h).view(1, 1, h, 1)
    img = 0.6 * img + 0.3 * (1 - yy) + 0.1 * torch.rand(n, 3, h, w, generator=g)
    for k in range(n):
        for _ in range(6):
            y0 = int(torch.randint(0, h - h // 4, (1,), generator=g))
            x0 = int(torch.randint(0, w - w // 6, (1,), generator=g))
            img[k, :, y0:y0 + h // 4, x0:x0 + w // 6] = torch.rand(3, 1, 1, generator=g)
    return img.clamp(0, 1).contiguous()


def area_taps(n_in, n_out):
    """INTER_AREA's weights on one axis (the rule of core/infer/area_resize.cpp): output d averages
    the input interval [d r, d r + r), r = n_in / n_out, partial pixels by the share covered,
    slivers of <= 1e-3 dropped. Returns (index [n_out, K], weight [n_out, K]), zero-padded."""
    r = n_in / n_out
    taps = []
    for d in range(n_out):
        a = d * r
        b = min(a + r, n_in)
        row = []
        s = int(np.floor(a))
        while s < n_in and s < b:
            overlap = min(s + 1, b) - max(s, a)
            if overlap >= 1 - 1e-12 or overlap > 1e-3:
                row.append((s, overlap / (b - a)))
            s += 1
        taps.append(row)
    k = max(len(t) for t in taps)
    idx = torch.zeros(n_out, k, dtype=torch.long)
    wgt = torch.zeros(n_out, k)
    for d, row in enumerate(taps):
        for j, (s_, w_) in enumerate(row):
            idx[d, j], wgt[d, j] = s_, w_
    return idx, wgt


def torch_area_preprocess(frame_u8, w, h, taps):
    """PyTorch eager's side of DepthModel::infer's preprocessing: an rgb8 [H, W, 3] frame to
    the network's [1, 3, h, w] input in [0, 1] with the same area weights (gathers and sums)."""
    (iy, wy), (ix, wx) = taps
    x = frame_u8.float()
    x = (x[iy] * wy[:, :, None, None]).sum(1)         # rows: [h, W, 3]
    x = (x[:, ix] * wx[None, :, :, None]).sum(2) / 255  # columns: [h, w, 3]
    return x.permute(2, 0, 1).unsqueeze(0).contiguous()


def make_camera_frames(w, h, n, seed):
    """make_frames at a camera's size as 8-bit values, [n, h, w, 3] (float32 holding 0..255)."""
    return (make_frames(w, h, n, seed) * 255).round().permute(0, 2, 3, 1).contiguous()


def load_python_model(path):
    card, tensors = read_checkpoint(path)
    layers = int(card.get("num_layers", 18))
    enc = arch.ResnetEncoder(layers)
    dec = arch.DepthDecoder(enc.num_ch_enc)

    def part(prefix):
        return OrderedDict((k[len(prefix):], torch.from_numpy(np.asarray(v, np.float32)))
                           for k, v in tensors.items() if k.startswith(prefix))

    missing, unexpected = enc.load_state_dict(part("encoder."), strict=False)
    if unexpected or any(not k.startswith("encoder.fc.") for k in missing):
        raise RuntimeError("encoder keys: missing %s unexpected %s" % (missing, unexpected))
    dec.load_state_dict(part("depth."), strict=True)
    enc.eval()
    dec.eval()
    return card, enc, dec


def conv_flops(enc, dec, w, h):
    """2*Cin/groups*Cout*kh*kw*Ho*Wo over every convolution the forward runs."""
    total = [0]

    def hook(m, inp, out):
        kh, kw = m.kernel_size
        total[0] += (2 * (m.in_channels // m.groups) * m.out_channels * kh * kw
                     * out.shape[2] * out.shape[3] * out.shape[0])

    hs = [m.register_forward_hook(hook) for net in (enc, dec) for m in net.modules()
          if isinstance(m, nn.Conv2d)]
    with torch.no_grad():
        dec(enc(torch.zeros(1, 3, h, w)))
    for x in hs:
        x.remove()
    return total[0]


def fmt_ms(ms):
    return "%.1f ms" % ms if ms < 1000 else "%.2f s" % (ms / 1000)


def _number(text, key):
    """The first number after ``key`` in ``text``."""
    i = text.index(key) + len(key)
    j = i
    while j < len(text) and not (text[j].isdigit() or text[j] == "-"):
        j += 1
    k = j
    while k < len(text) and (text[k].isdigit() or text[k] in ".-e"):
        k += 1
    return float(text[j:k])


def nodelet_overhead(bindir, tmp, model, threads):
    """``bench_depth_nodelet`` (launch/bench.launch, its own roscore) on a synthetic bag."""
    subprocess.run([os.path.join(bindir, "rcvc_synth"), "--out", tmp, "--drives", "1",
                    "--test-drives", "0", "--frames", "30", "--bag"], check=True,
                   capture_output=True)
    bag = os.path.join(tmp, "bags", "2026_01_01_drive_0001_sync.bag")
    out = subprocess.run(["roslaunch", "-p", "11511", os.path.join(ROOT, "launch", "bench.launch"),
                          "bag:=" + bag, "model:=" + model, "frames:=30",
                          "threads:=%d" % threads], capture_output=True, text=True,
                         timeout=900).stdout
    return OrderedDict(bare_ms=_number(out, "bare DepthModel::infer:  median"),
                       loop_ms=_number(out, "median end-to-end latency"),
                       overhead_ms=_number(out, "(paired per frame): median"),
                       overhead_pct=_number(out.split("(paired per frame): median")[1], "ms ("))


def adaptation_step(bindir, model, threads):
    out = subprocess.run([os.path.join(bindir, "bench_adaptation"), "--model", model,
                          "--threads", str(threads)], capture_output=True, text=True,
                         check=True).stdout
    size = out.split(" at ")[1].split(",")[0]
    paired = out.split("consistency (fine_tune off)")[1]
    return OrderedDict(size=size, consistency_ms=_number(out, "consistency (objective, no grad):"),
                       window_ms=_number(out, "one adaptation window (sum):"),
                       # onednn_inference_enabled() off, alternating in the same process
                       consistency_before_ms=_number(paired, "before"),
                       consistency_now_ms=_number(paired, "now"))


def vda_run(binary, threads, variant, n, reps, timeout=None):
    """One ``bench_speed vda`` process; None when it ran past ``timeout`` seconds."""
    try:
        out = subprocess.run([binary, "vda", variant, str(n), str(reps), "--threads",
                              str(threads)], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return None
    lines = [l for l in out.stdout.splitlines() if l.startswith("{")]
    if out.returncode != 0 or not lines:
        raise RuntimeError("bench_speed vda %s %d failed (%d): %s %s"
                           % (variant, n, out.returncode, out.stdout, out.stderr[-500:]))
    r = json.loads(lines[-1])
    r["n"] = n
    r["median_ms"] = median(r["ms"])
    r["peak_mb"] = r["hwm_kb"] / 1024.0
    r["grew_mb"] = (r["hwm_kb"] - r["hwm_before_kb"]) / 1024.0
    return r


def torch_worker(argv):
    """``--torch-worker MODEL FRAMES W H REPS THREADS``: PyTorch forward times, JSON."""
    model, frames_path, w, h, reps, threads = argv
    w, h, reps = int(w), int(h), int(reps)
    torch.set_num_threads(int(threads))
    _, enc, dec = load_python_model(model)
    _, t = read_checkpoint(frames_path)
    x = torch.from_numpy(t["frames_%dx%d" % (w, h)])
    with torch.no_grad():
        time_ms(reps, lambda i: dec(enc(x[i % len(x):i % len(x) + 1])))
        f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        ms = time_ms(reps, lambda i: dec(enc(x[i % len(x):i % len(x) + 1])), warmup=0)
    print(json.dumps({"ms": ms, "faults": (resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                                           - f0) / reps}))


def torch_default_malloc(model, frames_path, w, h, reps, threads):
    """The PyTorch forward in a child python3 with glibc's malloc defaults."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, os.path.abspath(__file__), "--torch-worker", model,
                          frames_path, str(w), str(h), str(reps), str(threads)],
                         env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.splitlines()[-1])


# -- the CPU it ran on ---------------------------------------------------------------

ISA_PROBE = """
import torch
x = torch.ones(1, 8, 8, 8).to_mkldnn()  # the reorder alone makes oneDNN print its info lines
try:
    torch.ops.aten.mkldnn_convolution(x, torch.ones(8, 8, 1, 1).to_mkldnn(), None,
                                      [0, 0], [1, 1], [1, 1], 1)
except Exception:
    pass
"""
ISA_LIMITS = ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA")


def cpu_model():
    """lscpu's "Model name", or "unknown"."""
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=30,
                             env=dict(os.environ, LC_ALL="C")).stdout
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    for line in out.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip() or "unknown"
    return "unknown"


def onednn_isa():
    """The ISA oneDNN dispatches to (its verbose info line, from one tiny oneDNN step in Debian's
    python3 with torch, in this environment), and its version; (None, None) when not found."""
    env = dict(os.environ, ONEDNN_VERBOSE="1", DNNL_VERBOSE="1")
    try:
        out = subprocess.run(["/usr/bin/python3", "-c", ISA_PROBE], capture_output=True,
                             text=True, timeout=120, env=env)
    except (OSError, subprocess.SubprocessError):
        return None, None
    isa = version = None
    for line in (out.stdout + "\n" + out.stderr).splitlines():
        for prefix in ("onednn_verbose,info,", "dnnl_verbose,info,"):
            if not line.startswith(prefix):
                continue
            info = line[len(prefix):].strip()
            if info.startswith("cpu,isa:") and isa is None:
                isa = info[len("cpu,isa:"):].strip() or None
            elif info.startswith(("oneDNN v", "DNNL v")) and version is None:
                version = info.split(" ")[1]
    return isa, version


def cpu_report():
    """One line: the CPU's model name and the ISA oneDNN dispatches to (with the ISA limit the
    environment sets, if any); "ISA: unknown" when the detection fails."""
    try:
        isa, version = onednn_isa()
    except Exception:  # noqa: BLE001 -- a report line, never a failure
        isa, version = None, None
    limits = ["%s=%s set" % (k, os.environ[k]) for k in ISA_LIMITS if os.environ.get(k)]
    text = "ISA: %s" % (isa or "unknown")
    if isa and version:
        text += " (oneDNN %s)" % version
    if limits:
        text += " [%s]" % ", ".join(limits)
    return "CPU: %s; %s" % (cpu_model(), text)


# -- the run: options, set-up, servers ---------------------------------------------------

# ours with another convolution choice: (bench_speed's "kernels" word, the key of its times)
KERNEL_VARIANTS = (("libtorch", "ours_lt"), ("onednn", "ours_1dnn"), ("heads_packed", "ours_hp"))


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bench", required=True, help="the bench_speed binary")
    ap.add_argument("--model", default=os.path.join(ROOT, "models", "default.rcvc"))
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    ap.add_argument("--rounds", type=int, default=3, help="C++/PyTorch turns per row")
    ap.add_argument("--reps", type=int, default=5, help="timed forwards per turn")
    ap.add_argument("--vda-seconds", type=float, default=3.0,
                    help="the reference VDA doubles n while one run stays under this")
    ap.add_argument("--vda-max-gib", type=float, default=12.0,
                    help="... and the next run's predicted peak under this")
    ap.add_argument("--skip", default="", help="comma list of rows to skip: "
                    "forward,roofline,infer,deform,vda,train,nodelet,adaptation")
    ap.add_argument("--spin", type=int, default=30000,
                    help="GOMP_SPINCOUNT of a second C++ process for the forward rows' "
                    "'bounded spin' line (0: no such line; the main column never spins)")
    ap.add_argument("--sizes", default=",".join("%dx%d" % s for s in SIZES),
                    help="forward rows' input sizes, WxH comma list (default: %(default)s)")
    ap.add_argument("--json", help="write every measurement here")
    ap.add_argument("--ort", help="folder holding node_modules/onnxruntime-node: adds ONNX "
                    "Runtime (CPU) on the same weights to the forward rows")
    return ap.parse_args(argv)


class Run:
    """What the sections share: the options, the PyTorch model, the frames, the servers, the
    measurements (``results``, the JSON) and the table's rows
    (section, what, ours, theirs, ratio / note)."""

    def __init__(self, a):
        self.a = a
        self.skip = set(s for s in a.skip.split(",") if s)
        torch.set_num_threads(a.threads)
        self.t_start = time.time()
        self.results = OrderedDict(threads=a.threads, torch=torch.__version__,
                                   torchvision=torchvision.__version__, model=a.model,
                                   loadavg_start=os.getloadavg())
        self.card, self.enc, self.dec = load_python_model(a.model)
        self.tmp = tempfile.mkdtemp(prefix="rcvc_speed_")
        self.frames = OrderedDict()
        self.sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
        for i, (w, h) in enumerate(self.sizes):
            self.frames["frames_%dx%d" % (w, h)] = make_frames(w, h, N_FRAMES, 100 + i)
        self.cameras = [] if "infer" in self.skip else CAMERAS
        for i, (w, h) in enumerate(self.cameras):
            self.frames["camera_%dx%d" % (w, h)] = make_camera_frames(w, h, N_FRAMES, 200 + i)
        self.frames_path = os.path.join(self.tmp, "frames.rcvc")
        write_checkpoint(self.frames_path, {"format": "rcvc-reference"},
                         OrderedDict((k, v.numpy()) for k, v in self.frames.items()))
        self.rows = []
        self.cpp = self.ort = self.spin = self.nowino = None

    def forward_pt(self, x):
        """PyTorch's forward of x (the caller holds torch.no_grad())."""
        return self.dec(self.enc(x))

    def row(self, *cells):
        self.rows.append(cells)


def load_frames(server, model, frames_path):
    """A C++ server with the model and the frames loaded."""
    server("load", model)
    server("frames", frames_path)
    return server


def start_servers(run):
    a = run.a
    run.cpp = Cpp(a.bench, a.threads)
    run.ort = Ort(a.ort, a.threads) if a.ort else None
    load_frames(run.cpp, a.model, run.frames_path)
    # The same binary whose OpenMP threads spin up to --spin times before they sleep (libgomp
    # reads GOMP_SPINCOUNT at start; OMP_WAIT_POLICY=PASSIVE alone means no spin, as in every
    # other column). ONNX Runtime's own thread pool spins by default.
    if a.spin > 0 and "forward" not in run.skip:
        run.spin = load_frames(Cpp(a.bench, a.threads, env={"GOMP_SPINCOUNT": str(a.spin)}),
                               a.model, run.frames_path)
    # The same binary choosing its kernels without oneDNN's Winograd convolution (before it
    # was a candidate; the choices are the process's, so another process).
    if "forward" not in run.skip:
        run.nowino = load_frames(Cpp(a.bench, a.threads, args=["--no-winograd"]),
                                 a.model, run.frames_path)


def fps(ms):
    return "%.2f FPS (%s)" % (1e3 / ms, fmt_ms(ms))


def max_abs(a, b):
    return float((a - b).abs().max())


# -- 1. parity and forward speed ----------------------------------------------------------

def forward_parity(run, server, name, w, h, ref, entry):
    """A C++ side's disparities as set now, against PyTorch's."""
    out = os.path.join(run.tmp, "disp_%s_%dx%d.rcvc" % (name, w, h))
    server("parity", w, h, out)
    got = [torch.from_numpy(read_checkpoint(out)[1]["disp_%d" % s]) for s in range(4)]
    entry["parity_" + name] = max(max_abs(got[s], ref[s]) for s in range(4))
    entry["parity0_" + name] = max_abs(got[0], ref[0])


def forward_entry(run, w, h):
    """One size's entry: its FLOP count and the parity of every side, no times yet."""
    cpp, x = run.cpp, run.frames["frames_%dx%d" % (w, h)]
    with torch.no_grad():
        ref = [run.forward_pt(x[i:i + 1]) for i in range(N_FRAMES)]
    ref = [torch.cat([r[("disp", s)] for r in ref], 0) for s in range(4)]
    entry = OrderedDict(flops=conv_flops(run.enc, run.dec, w, h))
    for path in ("fast", "reference"):
        cpp("path", path)
        forward_parity(run, cpp, path, w, h, ref, entry)
    cpp("path", "fast")
    for kernels, _ in KERNEL_VARIANTS:
        cpp("kernels", kernels)
        forward_parity(run, cpp, kernels, w, h, ref, entry)
    cpp("kernels", "prepacked")
    entry.update(ours=[], ours_ref=[], ours_lt=[], ours_1dnn=[], ours_hp=[], ours_spin=[],
                 ours_nowino=[], torch=[],
                 ort=[], ours_cpu=[], ours_spin_cpu=[], ort_cpu=[], torch_cpu=[])
    if run.nowino:
        forward_parity(run, run.nowino, "nowino", w, h, ref, entry)
    if run.ort:
        entry["ort_key"], entry["parity_ort"] = ort_prepare(run.ort, run.enc, run.dec, x, ref,
                                                            w, h, run.tmp)
    return entry


def forward_turn_cpp(run, e, w, h):
    """One turn of the C++ sides at one size: every variant of ours, --reps forwards each."""
    cpp, reps = run.cpp, run.a.reps
    cpp("path", "fast")
    r_ = cpp("forward", w, h, reps)
    e["ours"] += r_["ms"]
    e["ours_cpu"].append(r_["cpu_ms"])
    e.setdefault("ours_faults", []).append(r_["faults"])
    if run.spin:
        r_ = run.spin("forward", w, h, reps)
        e["ours_spin"] += r_["ms"]
        e["ours_spin_cpu"].append(r_["cpu_ms"])
    if run.nowino:
        e["ours_nowino"] += run.nowino("forward", w, h, reps)["ms"]
    for kernels, key in KERNEL_VARIANTS:
        cpp("kernels", kernels)
        e[key] += cpp("forward", w, h, reps)["ms"]
    cpp("kernels", "prepacked")
    cpp("path", "reference")
    e["ours_ref"] += cpp("forward", w, h, reps)["ms"]


def forward_turn_others(run, e, w, h, last):
    """One turn of PyTorch (and ONNX Runtime) at one size; in the last round, once, PyTorch
    with glibc's malloc defaults in a fresh process (it costs seconds)."""
    a, x = run.a, run.frames["frames_%dx%d" % (w, h)]
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    c0 = time.process_time()
    with torch.no_grad():
        e["torch"] += time_ms(a.reps, lambda i: run.forward_pt(x[i % N_FRAMES:i % N_FRAMES + 1]))
    e["torch_cpu"].append((time.process_time() - c0) * 1e3 / (a.reps + 2))
    e.setdefault("torch_faults", []).append(
        (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / (a.reps + 2))
    if run.ort:
        r_ = run.ort("forward", e["ort_key"], a.reps)
        e["ort"] += r_["ms"]
        e["ort_cpu"].append(r_["cpu_ms"])
    if last:
        e["torch_default_malloc"] = torch_default_malloc(a.model, run.frames_path, w, h,
                                                         a.reps * 2, a.threads)


def forward_rounds(run, fwd):
    """--rounds turns over every size, then the roofline convolution; its times."""
    roof = OrderedDict(nchw=[], cl=[])
    cin, cout, rh, rw, k = ROOF
    for r in range(run.a.rounds):
        for w, h in run.sizes:
            e = fwd["%dx%d" % (w, h)]
            forward_turn_cpp(run, e, w, h)
            forward_turn_others(run, e, w, h, r == run.a.rounds - 1)
        for fmt in ("nchw", "cl"):
            roof[fmt] += run.cpp("conv", cin, cout, rh, rw, k, 3, fmt)["ms"]
    run.cpp("path", "fast")
    return roof


def forward_medians(e):
    """e["median_ms"]: the medians of the always-measured columns."""
    e["median_ms"] = OrderedDict(ours=median(e["ours"]), ours_ref=median(e["ours_ref"]),
                                 ours_libtorch=median(e["ours_lt"]),
                                 ours_onednn_per_call=median(e["ours_1dnn"]),
                                 ours_heads_packed=median(e["ours_hp"]),
                                 torch=median(e["torch"]),
                                 torch_default_malloc=median(e["torch_default_malloc"]["ms"]))
    return e["median_ms"]


def before_row(run, label, ms, what, m):
    """A "before" of ours, against PyTorch and against ours now."""
    run.row("forward", label, fps(ms), "",
            "%.2fx (%s: %.2fx it)" % (m["torch"] / ms, what, ms / m["ours"]))


def forward_before_rows(run, e, m):
    """Ours as it was before each change, newest change first."""
    if run.nowino:
        nw = median(e["ours_nowino"])
        m["ours_no_winograd"] = nw
        before_row(run, "  ours choosing without oneDNN's Winograd kernel (before it was a "
                   "candidate; parity %.1e)" % e["parity_nowino"], nw, "Winograd a candidate", m)
    before_row(run, "  ours with the disparity heads prepacked too (before the one-channel "
               "kernel; parity %.1e)" % e["parity_heads_packed"], m["ours_heads_packed"],
               "one-channel heads", m)
    before_row(run, "  ours with one oneDNN call per convolution (its weight packed on every "
               "call: before prepacking; parity %.1e)" % e["parity_onednn"],
               m["ours_onednn_per_call"], "prepacked", m)
    before_row(run, "  ours with LibTorch's own convolution choice (before issue 15; parity "
               "%.1e)" % e["parity_libtorch"], m["ours_libtorch"], "oneDNN kernels", m)
    before_row(run, "  ours without the fast path (the folded forward before)", m["ours_ref"],
               "fast path", m)


def forward_other_rows(run, e, m):
    """ONNX Runtime and ours with a bounded spin, where measured."""
    ours, theirs, ort = m["ours"], m["torch"], run.ort
    if ort:
        ort_ms = median(e["ort"])
        m["onnxruntime"] = ort_ms
        run.row("forward", "  ONNX Runtime %s CPU, same weights (ONNX opset 13, fixed "
                "shape; parity %.1e; its threads spin: CPU time %s per forward)"
                % (ort.version, e["parity_ort"], fmt_ms(median(e["ort_cpu"]))), "",
                fps(ort_ms), "%.2fx" % (ort_ms / ours))
    if run.spin:
        sp = median(e["ours_spin"])
        m["ours_spin"] = sp
        run.row("forward", "  ours with a bounded spin (GOMP_SPINCOUNT=%d; CPU time %s "
                "per forward)" % (run.a.spin, fmt_ms(median(e["ours_spin_cpu"]))),
                fps(sp), "",
                "%.2fx%s" % (theirs / sp, "; ONNX Runtime / it: %.2fx"
                             % (median(e["ort"]) / sp) if ort else ""))


def forward_rows(run, key, e, best):
    """One size's rows: the forward against PyTorch, then every other column."""
    m = forward_medians(e)
    ours, theirs, theirs_dm = m["ours"], m["torch"], m["torch_default_malloc"]
    gf = e["flops"] / 1e9
    run.row("forward", "**DepthNet R18 %s forward**, batch 1 (%.1f GFLOP)" % (key, gf),
            fps(ours), fps(theirs), "**%.2fx**" % (theirs / ours))
    run.row("forward", "  CPU time per forward, all threads (ours never spins)",
            fmt_ms(median(e["ours_cpu"])), fmt_ms(median(e["torch_cpu"])), "")
    run.row("forward", "  parity: max abs disp difference (4 scales, %d frames)"
            % N_FRAMES, "%.1e" % e["parity_fast"], "",
            "fast path off: %.1e" % e["parity_reference"])
    forward_before_rows(run, e, m)
    forward_other_rows(run, e, m)
    run.row("forward", "  PyTorch in a plain python3 (glibc malloc defaults; "
            "page faults per forward)", "",
            "%.2f FPS (%s; %.0f faults)" % (1e3 / theirs_dm, fmt_ms(theirs_dm),
                                            e["torch_default_malloc"]["faults"]),
            "%.2fx" % (theirs_dm / ours))
    run.row("forward", "  page faults per forward (steady state, last turn)",
            "%.0f" % e["ours_faults"][-1], "%.0f" % e["torch_faults"][-1], "")
    run.row("forward", "  achieved GFLOP/s, a direct convolution's count (share of "
            "the roofline; Winograd convolutions multiply less, so ours can pass it)",
            "%.0f (%.0f%%)" % (gf * 1e3 / ours, 100 * gf * 1e3 / ours / best),
            "%.0f (%.0f%%)" % (gf * 1e3 / theirs, 100 * gf * 1e3 / theirs / best),
            "")


def roofline_result(run, roof):
    """results["roofline"] from its times; the better layout's GFLOP/s."""
    cin, cout, rh, rw, k = ROOF
    roof_flop = 2 * cin * cout * k * k * rh * rw
    roof_gflops = {f: roof_flop / median(v) / 1e6 for f, v in roof.items()}
    run.results["roofline"] = OrderedDict(shape=ROOF, flop=roof_flop, ms=roof,
                                          gflops=roof_gflops)
    return max(roof_gflops.values())


def roofline_row(run):
    cin, cout, rh, rw, k = ROOF
    r = run.results["roofline"]
    run.row("roofline", "**roofline**: one conv 3x3 %d->%d at %dx%d, batch 1 (%.1f GFLOP)"
            % (cin, cout, rw, rh, r["flop"] / 1e9),
            "%.0f GFLOP/s channels-last (NCHW %.0f)" % (r["gflops"]["cl"], r["gflops"]["nchw"]),
            "", "roofline = the better, %.0f" % max(r["gflops"].values()))


def forward_section(run):
    if "forward" in run.skip and "roofline" in run.skip:
        return
    fwd = OrderedDict()
    for w, h in run.sizes:
        fwd["%dx%d" % (w, h)] = forward_entry(run, w, h)
    roof = forward_rounds(run, fwd)
    best = roofline_result(run, roof)
    run.results["forward"] = fwd
    for key, e in fwd.items():
        forward_rows(run, key, e, best)
    roofline_row(run)


# -- 2b. a camera's own frame through DepthModel::infer -----------------------------------

def infer_camera(run, w, h, mw, mh):
    """One camera size: the parity of infer against PyTorch, then --rounds turns."""
    a, key = run.a, "%dx%d" % (w, h)
    cam = run.frames["camera_" + key].to(torch.uint8)
    taps = (area_taps(h, mh), area_taps(w, mw))
    with torch.no_grad():
        ref = torch.cat([run.forward_pt(torch_area_preprocess(cam[i], mw, mh, taps))[("disp", 0)]
                         for i in range(N_FRAMES)], 0)
    out = os.path.join(run.tmp, "infer_%s.rcvc" % key)
    run.cpp("infer_parity", w, h, out)
    _, got = read_checkpoint(out)
    e = OrderedDict(parity=max_abs(torch.from_numpy(got["disp_0"]), ref), ours=[], torch=[])
    for _ in range(a.rounds):
        e["ours"] += run.cpp("infer", w, h, a.reps)["ms"]
        with torch.no_grad():
            e["torch"] += time_ms(a.reps, lambda i: run.forward_pt(torch_area_preprocess(
                cam[i % N_FRAMES], mw, mh, taps)))
    e["median_ms"] = OrderedDict(ours=median(e["ours"]), torch=median(e["torch"]))
    return e


def infer_rows(run, key, e, mw, mh):
    fw = run.results.get("forward", {}).get("%dx%d" % (mw, mh))
    ours, theirs = e["median_ms"]["ours"], e["median_ms"]["torch"]
    run.row("infer", "**`DepthModel::infer` of a %s rgb8 frame** (area resize to "
            "%dx%d included; PyTorch: the same weights as gathers)" % (key, mw, mh),
            fps(ours), fps(theirs), "**%.2fx**" % (theirs / ours))
    run.row("infer", "  parity: max abs disp difference (scale 0, %d frames)%s"
            % (N_FRAMES, "; the bare %dx%d forward in this run: %s (infer is "
                         "%.2fx it)" % (mw, mh, fmt_ms(fw["median_ms"]["ours"]),
                                        ours / fw["median_ms"]["ours"])
               if fw else ""), "%.1e" % e["parity"], "", "")


def infer_section(run):
    if not run.cameras:
        return
    mw, mh = int(run.card.get("width", 320)), int(run.card.get("height", 96))
    ires = OrderedDict()
    for w, h in run.cameras:
        key = "%dx%d" % (w, h)
        ires[key] = e = infer_camera(run, w, h, mw, mh)
        infer_rows(run, key, e, mw, mh)
    run.results["infer"] = ires


# -- 3. deformable convolution --------------------------------------------------------------

DEFORM_SHAPES = [("320x96", 4, 64, 24, 80, 8), ("640x192", 4, 64, 48, 160, 8)]


def deform_shape(run, dres, name, b, c, h, w, g):
    """One OffsetNet shape, forward and forward+backward: ours against torchvision."""
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(b, c, h, w, generator=gen)
    off = 1.5 * torch.randn(b, 2 * g * 9, h, w, generator=gen)
    wt = torch.randn(c, c, 3, 3, generator=gen) / (c * 9) ** 0.5
    bias = 0.1 * torch.randn(c, generator=gen)
    gout = torch.randn(b, c, h, w, generator=gen)
    leaves = [t.clone().requires_grad_(True) for t in (x, off, wt, bias)]

    def tv_fwd(i):
        with torch.no_grad():
            torchvision.ops.deform_conv2d(x, off, wt, bias, stride=1, padding=1)

    def tv_bwd(i):
        for t in leaves:
            t.grad = None
        (torchvision.ops.deform_conv2d(*leaves, stride=1, padding=1) * gout).sum().backward()

    for mode, f in (("fwd", tv_fwd), ("fwdbwd", tv_bwd)):
        ours, theirs = [], []
        reps = 3
        for r in range(max(2, run.a.rounds - 1)):
            ours += run.cpp("deform", b, c, h, w, g, reps, mode)["ms"]
            theirs += time_ms(reps, f, warmup=1)
        dres["%s %s" % (name, mode)] = OrderedDict(shape=[b, c, h, w, g], ours=ours,
                                                   torchvision=theirs)
        mo, mt = median(ours), median(theirs)
        run.row("deform", "deform_conv2d at OffsetNet %s: in [%d,%d,%d,%d], G=%d, %s"
                % (name, b, c, h, w, g, "forward" if mode == "fwd" else "forward+backward"),
                fmt_ms(mo), fmt_ms(mt), "%.2fx" % (mt / mo))


def deform_section(run):
    if "deform" in run.skip:
        return
    dres = OrderedDict()
    for shape in DEFORM_SHAPES:
        deform_shape(run, dres, *shape)
    run.results["deform"] = dres


# -- 5. one training step -------------------------------------------------------------------

def train_section(run):
    if "train" in run.skip:
        return
    tr = run.cpp("train", 5)
    run.results["train"] = tr
    run.row("train", "Trainer::step, DFA+VDA, batch 4 at 320x96 (random init)",
            fmt_ms(median(tr["ms"])), "", "median of %d steps" % len(tr["ms"]))


# -- 4. VDA (a process per measurement) -----------------------------------------------------

def vda_largest_n(a, vres):
    """The reference's largest n: double n from 256 while one run (the first included: fresh
    pages are most of its cost) stays under --vda-seconds and the next run's memory, predicted
    linearly, under --vda-max-gib. A probe is a warm-up and one timed run, stopped once it
    cannot be under the limit. Returns (the largest n that passed or None, the n that ran
    too long or None); the probes go to vres["probes"]."""
    limit = a.vda_seconds * 1e3
    n, ok, over = 256, None, None
    while n <= 1 << 16:
        r = vda_run(a.bench, a.threads, "reference", n, 1, timeout=3 * a.vda_seconds + 5)
        vres["probes"].append(OrderedDict(n=n, ms=r["ms"] if r else "timed out"))
        if r is None or max(r["ms"]) > limit:
            over = n
            break
        ok = n
        if 2 * r["grew_mb"] / 1024.0 > a.vda_max_gib:
            break
        n *= 2
    return ok, over


def vda_cell(r):
    return "%s, peak RSS +%.0f MB" % (fmt_ms(r["median_ms"]), r["grew_mb"])


def vda_section(run):
    if "vda" in run.skip:
        return
    a = run.a
    vres = OrderedDict(probes=[])
    ok, over = vda_largest_n(a, vres)
    ref = vda_run(a.bench, a.threads, "reference", ok or 256, 3)
    fast_same = vda_run(a.bench, a.threads, "fast", ref["n"], 10)
    fast_full = vda_run(a.bench, a.threads, "fast", VDA_FULL_N, 10)
    vres.update(reference=ref, fast_same_n=fast_same, fast_full=fast_full)
    run.results["vda"] = vres
    run.row("vda", "VDA fwd+bwd, reference ([n, cells] table), n=%d, %d cells"
            % (ref["n"], ref["cells"]), vda_cell(ref), "",
            "the largest n (doubling from 256) under %.0f s a run%s"
            % (a.vda_seconds, "; n=%d took longer" % over if over else ""))
    run.row("vda", "VDA fwd+bwd, fast, same n=%d" % fast_same["n"], vda_cell(fast_same), "",
            "%.0fx the reference" % (ref["median_ms"] / fast_same["median_ms"]))
    run.row("vda", "VDA fwd+bwd, fast, n=%d (640x192)" % fast_full["n"], vda_cell(fast_full),
            "", "")


# -- 5. the nodelet path and one adaptation window (programs of their own) -------------------

def nodelet_section(run):
    if "nodelet" in run.skip:
        return
    a = run.a
    nres = nodelet_overhead(os.path.dirname(a.bench), run.tmp, a.model, a.threads)
    run.results["nodelet"] = nres
    run.row("nodelet", "depth nodelet, Image in -> depth + camera_info + colour + "
            "cloud out, 640x192 camera, vs bare `DepthModel::infer` (same frames)",
            "%.1f ms (bare %.1f ms)" % (nres["loop_ms"], nres["bare_ms"]), "",
            "overhead %.1f ms = %.1f %% of the forward (paired median)"
            % (nres["overhead_ms"], nres["overhead_pct"]))


def adaptation_section(run):
    if "adaptation" in run.skip:
        return
    a = run.a
    ares = adaptation_step(os.path.dirname(a.bench), a.model, a.threads)
    run.results["adaptation"] = ares
    run.row("adaptation", "one adaptation window at %s (consistency + 1 fine-tuning "
            "step + guard)" % ares["size"], fmt_ms(ares["window_ms"]), "",
            "consistency alone %s (LibTorch's own convolution choice, same run: "
            "%s, %.2fx)" % (fmt_ms(ares["consistency_ms"]),
                            fmt_ms(ares["consistency_before_ms"]),
                            ares["consistency_before_ms"] / ares["consistency_now_ms"]))


# -- the table ------------------------------------------------------------------------------

def finish(run):
    """The side servers closed, the frames deleted, the end of the run in results."""
    if run.spin:
        run.spin.close()
    if run.nowino:
        run.nowino.close()
    shutil.rmtree(run.tmp, ignore_errors=True)
    run.results["loadavg_end"] = os.getloadavg()
    run.results["seconds"] = time.time() - run.t_start


def print_table(run):
    a, results = run.a, run.results
    head = ("what", "ours (C++)", "PyTorch / torchvision", "ours/theirs (speed)")
    table = [head, ("---",) * 4] + [r[1:] for r in run.rows]
    print("threads %d, torch %s, torchvision %s, model %s; load average %.2f at start, "
          "%.2f at end; %.0f s" % (a.threads, torch.__version__, torchvision.__version__,
                                  os.path.relpath(a.model, ROOT), results["loadavg_start"][0],
                                  results["loadavg_end"][0], results["seconds"]))
    for r in table:
        print("| " + " | ".join(r) + " |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=1)


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--torch-worker":
        return torch_worker(sys.argv[2:])
    a = parse_args()
    cpu = cpu_report()
    print(cpu, flush=True)  # the top of the output: the CPU the table below ran on
    run = Run(a)
    run.results["cpu"] = cpu
    start_servers(run)
    forward_section(run)
    infer_section(run)
    deform_section(run)
    train_section(run)
    run.cpp.close()
    if run.ort:
        run.ort.close()
    vda_section(run)
    nodelet_section(run)
    adaptation_section(run)
    finish(run)
    print_table(run)


if __name__ == "__main__":
    main()

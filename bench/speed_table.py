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
    """INTER_AREA's weights on one axis (the rule of core/area_resize.cpp): output d averages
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


def main():
    if len(sys.argv) > 1 and sys.argv[1] == "--torch-worker":
        return torch_worker(sys.argv[2:])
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
    a = ap.parse_args()
    skip = set(s for s in a.skip.split(",") if s)

    torch.set_num_threads(a.threads)
    t_start = time.time()
    results = OrderedDict(threads=a.threads, torch=torch.__version__,
                          torchvision=torchvision.__version__, model=a.model,
                          loadavg_start=os.getloadavg())
    card, enc, dec = load_python_model(a.model)
    tmp = tempfile.mkdtemp(prefix="rcvc_speed_")
    frames = OrderedDict()
    sizes = [tuple(int(v) for v in s.split("x")) for s in a.sizes.split(",")]
    for i, (w, h) in enumerate(sizes):
        frames["frames_%dx%d" % (w, h)] = make_frames(w, h, N_FRAMES, 100 + i)
    cameras = [] if "infer" in skip else CAMERAS
    for i, (w, h) in enumerate(cameras):
        frames["camera_%dx%d" % (w, h)] = make_camera_frames(w, h, N_FRAMES, 200 + i)
    frames_path = os.path.join(tmp, "frames.rcvc")
    write_checkpoint(frames_path, {"format": "rcvc-reference"},
                     OrderedDict((k, v.numpy()) for k, v in frames.items()))

    cpp = Cpp(a.bench, a.threads)
    ort = Ort(a.ort, a.threads) if a.ort else None
    cpp("load", a.model)
    cpp("frames", frames_path)
    # The same binary whose OpenMP threads spin up to --spin times before they sleep (libgomp
    # reads GOMP_SPINCOUNT at start; OMP_WAIT_POLICY=PASSIVE alone means no spin, as in every
    # other column). ONNX Runtime's own thread pool spins by default.
    spin = None
    if a.spin > 0 and "forward" not in skip:
        spin = Cpp(a.bench, a.threads, env={"GOMP_SPINCOUNT": str(a.spin)})
        spin("load", a.model)
        spin("frames", frames_path)
    # The same binary choosing its kernels without oneDNN's Winograd convolution (before it
    # was a candidate; the choices are the process's, so another process).
    nowino = None
    if "forward" not in skip:
        nowino = Cpp(a.bench, a.threads, args=["--no-winograd"])
        nowino("load", a.model)
        nowino("frames", frames_path)
    rows = []  # (section, what, ours, theirs, ratio / note)

    # -- 1. parity and forward speed --------------------------------------------------
    fwd = OrderedDict()
    if "forward" not in skip or "roofline" not in skip:
        for w, h in sizes:
            x = frames["frames_%dx%d" % (w, h)]
            with torch.no_grad():
                ref = [dec(enc(x[i:i + 1])) for i in range(N_FRAMES)]
            ref = [torch.cat([r[("disp", s)] for r in ref], 0) for s in range(4)]
            entry = OrderedDict(flops=conv_flops(enc, dec, w, h))

            def parity(name, server=cpp):  # a C++ side's disparities as set now, against PyTorch's
                out = os.path.join(tmp, "disp_%s_%dx%d.rcvc" % (name, w, h))
                server("parity", w, h, out)
                got = [torch.from_numpy(read_checkpoint(out)[1]["disp_%d" % s]) for s in range(4)]
                entry["parity_" + name] = max(float((got[s] - ref[s]).abs().max())
                                              for s in range(4))
                entry["parity0_" + name] = float((got[0] - ref[0]).abs().max())

            for path in ("fast", "reference"):
                cpp("path", path)
                parity(path)
            cpp("path", "fast")
            for kernels in ("libtorch", "onednn", "heads_packed"):
                cpp("kernels", kernels)
                parity(kernels)
            cpp("kernels", "prepacked")
            entry.update(ours=[], ours_ref=[], ours_lt=[], ours_1dnn=[], ours_hp=[], ours_spin=[],
                         ours_nowino=[], torch=[],
                         ort=[], ours_cpu=[], ours_spin_cpu=[], ort_cpu=[], torch_cpu=[])
            if nowino:
                parity("nowino", nowino)
            if ort:
                entry["ort_key"], entry["parity_ort"] = ort_prepare(ort, enc, dec, x, ref, w, h,
                                                                    tmp)
            fwd["%dx%d" % (w, h)] = entry

        roof = OrderedDict(nchw=[], cl=[])
        cin, cout, rh, rw, k = ROOF
        for r in range(a.rounds):
            for w, h in sizes:
                e = fwd["%dx%d" % (w, h)]
                x = frames["frames_%dx%d" % (w, h)]
                cpp("path", "fast")
                r_ = cpp("forward", w, h, a.reps)
                e["ours"] += r_["ms"]
                e["ours_cpu"].append(r_["cpu_ms"])
                e.setdefault("ours_faults", []).append(r_["faults"])
                if spin:
                    r_ = spin("forward", w, h, a.reps)
                    e["ours_spin"] += r_["ms"]
                    e["ours_spin_cpu"].append(r_["cpu_ms"])
                if nowino:
                    e["ours_nowino"] += nowino("forward", w, h, a.reps)["ms"]
                cpp("kernels", "libtorch")
                e["ours_lt"] += cpp("forward", w, h, a.reps)["ms"]
                cpp("kernels", "onednn")
                e["ours_1dnn"] += cpp("forward", w, h, a.reps)["ms"]
                cpp("kernels", "heads_packed")
                e["ours_hp"] += cpp("forward", w, h, a.reps)["ms"]
                cpp("kernels", "prepacked")
                cpp("path", "reference")
                e["ours_ref"] += cpp("forward", w, h, a.reps)["ms"]
                f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                c0 = time.process_time()
                with torch.no_grad():
                    e["torch"] += time_ms(a.reps, lambda i: dec(enc(x[i % N_FRAMES:i % N_FRAMES + 1])))
                e["torch_cpu"].append((time.process_time() - c0) * 1e3 / (a.reps + 2))
                e.setdefault("torch_faults", []).append(
                    (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / (a.reps + 2))
                if ort:
                    r_ = ort("forward", e["ort_key"], a.reps)
                    e["ort"] += r_["ms"]
                    e["ort_cpu"].append(r_["cpu_ms"])
                if r == a.rounds - 1:  # once: a fresh process costs seconds
                    e["torch_default_malloc"] = torch_default_malloc(
                        a.model, frames_path, w, h, a.reps * 2, a.threads)
            for fmt in ("nchw", "cl"):
                roof[fmt] += cpp("conv", cin, cout, rh, rw, k, 3, fmt)["ms"]
        cpp("path", "fast")
        roof_flop = 2 * cin * cout * k * k * rh * rw
        roof_gflops = {f: roof_flop / median(v) / 1e6 for f, v in roof.items()}
        best = max(roof_gflops.values())
        results["roofline"] = OrderedDict(shape=ROOF, flop=roof_flop, ms=roof,
                                          gflops=roof_gflops)
        results["forward"] = fwd
        for key, e in fwd.items():
            ours, ours_ref, theirs = median(e["ours"]), median(e["ours_ref"]), median(e["torch"])
            ours_lt, ours_1dnn = median(e["ours_lt"]), median(e["ours_1dnn"])
            ours_hp = median(e["ours_hp"])
            theirs_dm = median(e["torch_default_malloc"]["ms"])
            e["median_ms"] = OrderedDict(ours=ours, ours_ref=ours_ref, ours_libtorch=ours_lt,
                                         ours_onednn_per_call=ours_1dnn,
                                         ours_heads_packed=ours_hp,
                                         torch=theirs,
                                         torch_default_malloc=theirs_dm)
            gf = e["flops"] / 1e9
            rows.append(("forward", "**DepthNet R18 %s forward**, batch 1 (%.1f GFLOP)" % (key, gf),
                         "%.2f FPS (%s)" % (1e3 / ours, fmt_ms(ours)),
                         "%.2f FPS (%s)" % (1e3 / theirs, fmt_ms(theirs)),
                         "**%.2fx**" % (theirs / ours)))
            rows.append(("forward", "  CPU time per forward, all threads (ours never spins)",
                         fmt_ms(median(e["ours_cpu"])), fmt_ms(median(e["torch_cpu"])), ""))
            rows.append(("forward", "  parity: max abs disp difference (4 scales, %d frames)"
                         % N_FRAMES, "%.1e" % e["parity_fast"], "",
                         "fast path off: %.1e" % e["parity_reference"]))
            def before_row(label, ms, what):  # a "before" of ours, against PyTorch and ours
                rows.append(("forward", label, "%.2f FPS (%s)" % (1e3 / ms, fmt_ms(ms)), "",
                             "%.2fx (%s: %.2fx it)" % (theirs / ms, what, ms / ours)))

            if nowino:
                nw = median(e["ours_nowino"])
                e["median_ms"]["ours_no_winograd"] = nw
                before_row("  ours choosing without oneDNN's Winograd kernel (before it was a "
                           "candidate; parity %.1e)" % e["parity_nowino"], nw,
                           "Winograd a candidate")
            before_row("  ours with the disparity heads prepacked too (before the one-channel "
                       "kernel; parity %.1e)" % e["parity_heads_packed"], ours_hp,
                       "one-channel heads")
            before_row("  ours with one oneDNN call per convolution (its weight packed on every "
                       "call: before prepacking; parity %.1e)" % e["parity_onednn"], ours_1dnn,
                       "prepacked")
            before_row("  ours with LibTorch's own convolution choice (before issue 15; parity "
                       "%.1e)" % e["parity_libtorch"], ours_lt, "oneDNN kernels")
            before_row("  ours without the fast path (the folded forward before)", ours_ref,
                       "fast path")
            if ort:
                ort_ms = median(e["ort"])
                e["median_ms"]["onnxruntime"] = ort_ms
                rows.append(("forward", "  ONNX Runtime %s CPU, same weights (ONNX opset 13, fixed "
                             "shape; parity %.1e; its threads spin: CPU time %s per forward)"
                             % (ort.version, e["parity_ort"], fmt_ms(median(e["ort_cpu"]))), "",
                             "%.2f FPS (%s)" % (1e3 / ort_ms, fmt_ms(ort_ms)),
                             "%.2fx" % (ort_ms / ours)))
            if spin:
                sp = median(e["ours_spin"])
                e["median_ms"]["ours_spin"] = sp
                rows.append(("forward", "  ours with a bounded spin (GOMP_SPINCOUNT=%d; CPU time %s "
                             "per forward)" % (a.spin, fmt_ms(median(e["ours_spin_cpu"]))),
                             "%.2f FPS (%s)" % (1e3 / sp, fmt_ms(sp)), "",
                             "%.2fx%s" % (theirs / sp, "; ONNX Runtime / it: %.2fx"
                                          % (median(e["ort"]) / sp) if ort else "")))
            rows.append(("forward", "  PyTorch in a plain python3 (glibc malloc defaults; "
                         "page faults per forward)", "",
                         "%.2f FPS (%s; %.0f faults)" % (1e3 / theirs_dm, fmt_ms(theirs_dm),
                                                         e["torch_default_malloc"]["faults"]),
                         "%.2fx" % (theirs_dm / ours)))
            rows.append(("forward", "  page faults per forward (steady state, last turn)",
                         "%.0f" % e["ours_faults"][-1], "%.0f" % e["torch_faults"][-1], ""))
            rows.append(("forward", "  achieved GFLOP/s, a direct convolution's count (share of "
                         "the roofline; Winograd convolutions multiply less, so ours can pass it)",
                         "%.0f (%.0f%%)" % (gf * 1e3 / ours, 100 * gf * 1e3 / ours / best),
                         "%.0f (%.0f%%)" % (gf * 1e3 / theirs, 100 * gf * 1e3 / theirs / best),
                         ""))
        rows.append(("roofline", "**roofline**: one conv 3x3 %d->%d at %dx%d, batch 1 (%.1f GFLOP)"
                     % (cin, cout, rw, rh, roof_flop / 1e9),
                     "%.0f GFLOP/s channels-last (NCHW %.0f)" % (roof_gflops["cl"],
                                                                roof_gflops["nchw"]),
                     "", "roofline = the better, %.0f" % best))

    # -- 2b. a camera's own frame through DepthModel::infer ------------------------------
    if cameras:
        mw, mh = int(card.get("width", 320)), int(card.get("height", 96))
        ires = OrderedDict()
        for w, h in cameras:
            key = "%dx%d" % (w, h)
            cam = frames["camera_" + key].to(torch.uint8)
            taps = (area_taps(h, mh), area_taps(w, mw))
            with torch.no_grad():
                ref = torch.cat([dec(enc(torch_area_preprocess(cam[i], mw, mh, taps)))[("disp", 0)]
                                 for i in range(N_FRAMES)], 0)
            out = os.path.join(tmp, "infer_%s.rcvc" % key)
            cpp("infer_parity", w, h, out)
            _, got = read_checkpoint(out)
            e = OrderedDict(parity=float((torch.from_numpy(got["disp_0"]) - ref).abs().max()),
                            ours=[], torch=[])
            for _ in range(a.rounds):
                e["ours"] += cpp("infer", w, h, a.reps)["ms"]
                with torch.no_grad():
                    e["torch"] += time_ms(a.reps, lambda i: dec(enc(torch_area_preprocess(
                        cam[i % N_FRAMES], mw, mh, taps))))
            e["median_ms"] = OrderedDict(ours=median(e["ours"]), torch=median(e["torch"]))
            fw = results.get("forward", {}).get("%dx%d" % (mw, mh))
            ires[key] = e
            ours, theirs = e["median_ms"]["ours"], e["median_ms"]["torch"]
            rows.append(("infer", "**`DepthModel::infer` of a %s rgb8 frame** (area resize to "
                         "%dx%d included; PyTorch: the same weights as gathers)" % (key, mw, mh),
                         "%.2f FPS (%s)" % (1e3 / ours, fmt_ms(ours)),
                         "%.2f FPS (%s)" % (1e3 / theirs, fmt_ms(theirs)),
                         "**%.2fx**" % (theirs / ours)))
            rows.append(("infer", "  parity: max abs disp difference (scale 0, %d frames)%s"
                         % (N_FRAMES, "; the bare %dx%d forward in this run: %s (infer is "
                                      "%.2fx it)" % (mw, mh, fmt_ms(fw["median_ms"]["ours"]),
                                                     ours / fw["median_ms"]["ours"])
                            if fw else ""), "%.1e" % e["parity"], "", ""))
        results["infer"] = ires

    # -- 3. deformable convolution ----------------------------------------------------
    if "deform" not in skip:
        dres = OrderedDict()
        shapes = [("320x96", 4, 64, 24, 80, 8), ("640x192", 4, 64, 48, 160, 8)]
        for name, b, c, h, w, g in shapes:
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
                for r in range(max(2, a.rounds - 1)):
                    ours += cpp("deform", b, c, h, w, g, reps, mode)["ms"]
                    theirs += time_ms(reps, f, warmup=1)
                e = OrderedDict(shape=[b, c, h, w, g], ours=ours, torchvision=theirs)
                dres["%s %s" % (name, mode)] = e
                mo, mt = median(ours), median(theirs)
                rows.append(("deform", "deform_conv2d at OffsetNet %s: in [%d,%d,%d,%d], G=%d, %s"
                             % (name, b, c, h, w, g,
                                "forward" if mode == "fwd" else "forward+backward"),
                             fmt_ms(mo), fmt_ms(mt), "%.2fx" % (mt / mo)))
        results["deform"] = dres

    # -- 5. one training step ---------------------------------------------------------
    if "train" not in skip:
        tr = cpp("train", 5)
        results["train"] = tr
        rows.append(("train", "Trainer::step, DFA+VDA, batch 4 at 320x96 (random init)",
                     fmt_ms(median(tr["ms"])), "", "median of %d steps" % len(tr["ms"])))
    cpp.close()
    if ort:
        ort.close()

    # -- 4. VDA (a process per measurement) -------------------------------------------
    if "vda" not in skip:
        # The reference's largest n: double n from 256 while one run (the first included:
        # fresh pages are most of its cost) stays under --vda-seconds and the next run's
        # memory, predicted linearly, under --vda-max-gib. A probe is a warm-up and one
        # timed run, stopped once it cannot be under the limit.
        limit = a.vda_seconds * 1e3
        vres = OrderedDict(probes=[])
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
        ref = vda_run(a.bench, a.threads, "reference", ok or 256, 3)
        fast_same = vda_run(a.bench, a.threads, "fast", ref["n"], 10)
        fast_full = vda_run(a.bench, a.threads, "fast", VDA_FULL_N, 10)
        vres.update(reference=ref, fast_same_n=fast_same, fast_full=fast_full)
        results["vda"] = vres
        rows.append(("vda", "VDA fwd+bwd, reference ([n, cells] table), n=%d, %d cells"
                     % (ref["n"], ref["cells"]),
                     "%s, peak RSS +%.0f MB" % (fmt_ms(ref["median_ms"]), ref["grew_mb"]), "",
                     "the largest n (doubling from 256) under %.0f s a run%s"
                     % (a.vda_seconds, "; n=%d took longer" % over if over else "")))
        rows.append(("vda", "VDA fwd+bwd, fast, same n=%d" % fast_same["n"],
                     "%s, peak RSS +%.0f MB" % (fmt_ms(fast_same["median_ms"]),
                                                fast_same["grew_mb"]), "",
                     "%.0fx the reference" % (ref["median_ms"] / fast_same["median_ms"])))
        rows.append(("vda", "VDA fwd+bwd, fast, n=%d (640x192)" % fast_full["n"],
                     "%s, peak RSS +%.0f MB" % (fmt_ms(fast_full["median_ms"]),
                                                fast_full["grew_mb"]), "", ""))

    # -- 5. the nodelet path and one adaptation window (programs of their own) ---------
    bindir = os.path.dirname(a.bench)
    if "nodelet" not in skip:
        nres = nodelet_overhead(bindir, tmp, a.model, a.threads)
        results["nodelet"] = nres
        rows.append(("nodelet", "depth nodelet, Image in -> depth + camera_info + colour + "
                     "cloud out, 640x192 camera, vs bare `DepthModel::infer` (same frames)",
                     "%.1f ms (bare %.1f ms)" % (nres["loop_ms"], nres["bare_ms"]), "",
                     "overhead %.1f ms = %.1f %% of the forward (paired median)"
                     % (nres["overhead_ms"], nres["overhead_pct"])))
    if "adaptation" not in skip:
        ares = adaptation_step(bindir, a.model, a.threads)
        results["adaptation"] = ares
        rows.append(("adaptation", "one adaptation window at %s (consistency + 1 fine-tuning "
                     "step + guard)" % ares["size"], fmt_ms(ares["window_ms"]), "",
                     "consistency alone %s (LibTorch's own convolution choice, same run: "
                     "%s, %.2fx)" % (fmt_ms(ares["consistency_ms"]),
                                     fmt_ms(ares["consistency_before_ms"]),
                                     ares["consistency_before_ms"] / ares["consistency_now_ms"])))

    if spin:
        spin.close()
    if nowino:
        nowino.close()
    shutil.rmtree(tmp, ignore_errors=True)
    results["loadavg_end"] = os.getloadavg()
    results["seconds"] = time.time() - t_start

    head = ("what", "ours (C++)", "PyTorch / torchvision", "ours/theirs (speed)")
    table = [head, ("---",) * 4] + [r[1:] for r in rows]
    print("threads %d, torch %s, torchvision %s, model %s; load average %.2f at start, "
          "%.2f at end; %.0f s" % (a.threads, torch.__version__, torchvision.__version__,
                                  os.path.relpath(a.model, ROOT), results["loadavg_start"][0],
                                  results["loadavg_end"][0], results["seconds"]))
    for r in table:
        print("| " + " | ".join(r) + " |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()

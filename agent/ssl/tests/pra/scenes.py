#!/usr/bin/env python3
"""Reverberant SSL test scenes made with pyroomacoustics, an independent simulator (its image-source method,
not af-ssl's own synthesis), for af-ssl's `pra` accuracy test (issue 18).

Every scene is a shoebox room whose walls are set by Sabine's formula for the RT60 asked, an Azure-Kinect-like
7-microphone array (geometry read from the device file, mic frame = room axes translated to the array centre)
and real speech (CMU ARCTIC, $AF_DATA/audio/speech) or real noise ($AF_DATA/audio/noise). A moving talker is
simulated as a sequence of short segments: each Hann-windowed segment of the dry signal (50 % overlap, the windows
sum to one) is convolved with the room impulse responses of the talker's position at the segment's centre and
the results are added, a crossfade between the positions.

Kinds (several variants of each; start azimuths, utterances, room sizes and distances drawn from a fixed seed):
  move15  talker walking around the array at 15 deg/s, RT60 0.4 s
  move45  talker walking around the array at 45 deg/s, RT60 0.3 s
  two35   two still talkers 35 degrees apart talking at once, RT60 0.3 s
  offgrid still talker off the 5-degree grid, RT60 0.3 s
  noise   still talker with diffuse noise (16 noise sources spread over the room) at 5 dB SNR, RT60 0.3 s

Output in --out: NAME.wav (7 channels, 16 kHz, 32-bit float) and NAME.csv (every 10 ms: time_s, then for each
source az_deg and active; active = the dry source's energy over 16 ms around the time the direct sound reaches
the array exceeds 1 % of its mean over the utterance), index.csv (name, kind, rt60, sources, room), and
manifest.txt last, naming the script's hash, so a caller can tell a complete, current set.
"""

import argparse
import math
import os
import sys
import tomllib

import numpy as np
import pyroomacoustics as pra
import scipy.io.wavfile as wavfile
import scipy.signal as sig

FS = 16000
C = 343.0
LEAD_S = 1.0  # sensor noise only at the start: the localiser warms up and learns the noise floor
SPEECH_FILES = [
    "cmu_arctic_us_aew_a0001.wav",
    "cmu_arctic_us_axb_a0004.wav",
    "arctic_a0010.wav",
    "cmu_arctic_us_aew_a0002.wav",
    "cmu_arctic_us_axb_a0005.wav",
    "cmu_arctic_us_aew_a0003.wav",
    "cmu_arctic_us_axb_a0006.wav",
]
NOISE_FILES = ["doing_the_dishes.wav", "exercise_bike.wav"]
# Segment hop of a moving source: 40 ms, so at 45 deg/s the position steps by 1.8 degrees.
SEG_HOP = 640
# Bumped whenever what a scene holds changes; a scene whose NAME.done names this version is not made again.
VERSION = 1


def load_mono(path):
    rate, raw = wavfile.read(path)
    x = raw.astype(np.float64)
    if x.ndim > 1:
        x = x[:, 0]
    if np.issubdtype(raw.dtype, np.integer):
        x /= float(np.iinfo(raw.dtype).max) + 1.0
    if rate != FS:
        x = sig.resample_poly(x, FS, rate)
    return x


def speech(data, seconds, first):
    """Utterances chained from `first` on (their own leading and trailing silences kept), unit RMS."""
    out = []
    n = int(seconds * FS)
    i = first
    while sum(len(u) for u in out) < n:
        out.append(load_mono(os.path.join(data, "speech", SPEECH_FILES[i % len(SPEECH_FILES)])))
        i += 1
    x = np.concatenate(out)[:n]
    return x / np.sqrt(np.mean(x**2))


def mic_positions(device):
    with open(device, "rb") as f:
        dev = tomllib.load(f)
    m = dev["microphones"]
    pos = np.array(m["positions"], dtype=float)
    order = m.get("channels", list(range(len(pos))))
    return pos[order]  # channel order


def room_for(dim, rt60):
    absorption, max_order = pra.inverse_sabine(rt60, dim)
    return pra.ShoeBox(dim, fs=FS, materials=pra.Material(absorption), max_order=max_order, air_absorption=False)


def rirs(dim, rt60, mics, src):
    """Impulse responses (list per mic) from src to every microphone."""
    room = room_for(dim, rt60)
    room.add_source(list(src))
    room.add_microphone_array(pra.MicrophoneArray(mics.T, FS))
    room.compute_rir()
    return [room.rir[m][0] for m in range(mics.shape[0])]


def render_static(dim, rt60, mics, src, dry):
    h = rirs(dim, rt60, mics, src)
    n = len(dry)
    out = np.zeros((mics.shape[0], n))
    for m in range(mics.shape[0]):
        out[m] = sig.fftconvolve(dry, h[m])[:n]
    return out


def render_moving(dim, rt60, mics, position_at, dry):
    """position_at(t) -> xyz at time t (s). Overlap-add of Hann-windowed segments, each through its own RIRs."""
    n = len(dry)
    out = np.zeros((mics.shape[0], n))
    win = np.hanning(2 * SEG_HOP + 1)[:-1]  # periodic Hann: shifted copies at SEG_HOP sum to one
    start = -SEG_HOP
    while start < n:
        a, b = max(start, 0), min(start + 2 * SEG_HOP, n)
        seg = dry[a:b] * win[a - start : b - start]
        if np.any(seg):
            centre = (start + SEG_HOP) / FS
            h = rirs(dim, rt60, mics, position_at(centre))
            for m in range(mics.shape[0]):
                y = sig.fftconvolve(seg, h[m])
                e = min(n, a + len(y))
                out[m, a:e] += y[: e - a]
        start += SEG_HOP
    return out


def activity(dry, delay_s, times):
    win = 256
    mean = np.mean(dry[np.abs(dry) > 0] ** 2) if np.any(dry) else 1.0
    act = []
    for t in times:
        c = int(round((t - delay_s) * FS))
        a, b = max(c - win // 2, 0), min(c + win // 2, len(dry))
        act.append(1 if b > a and np.mean(dry[a:b] ** 2) > 0.01 * mean else 0)
    return act


def azimuth(centre, p):
    return math.degrees(math.atan2(p[1] - centre[1], p[0] - centre[0]))


def wrap(a):
    return (a + 180.0) % 360.0 - 180.0 if (a + 180.0) % 360.0 != 0.0 else 180.0


def done(out_dir, name):
    p = os.path.join(out_dir, name + ".done")
    return os.path.exists(p) and open(p).read().strip() == f"v{VERSION}"


def write_scene(out_dir, name, x, sources, rng, index, kind, rt60, dim):
    """sources: list of (azimuth(t) function, dry signal, delay_s); x None: the scene is current, only the
    random numbers it would draw are drawn."""
    if x is None:
        n = len(sources[0][1])
        rng.standard_normal((7, n))
        index.append(f"{name},{kind},{rt60},{len(sources)},{dim[0]:.2f}x{dim[1]:.2f}x{dim[2]:.2f}")
        return
    n = x.shape[1]
    level = np.sqrt(np.mean(x[0] ** 2))
    x = x + rng.standard_normal(x.shape) * level * 10 ** (-40 / 20)  # sensor noise 40 dB below the scene
    x = 0.25 * x / np.max(np.abs(x))
    wavfile.write(os.path.join(out_dir, name + ".wav"), FS, x.T.astype(np.float32))
    times = np.arange(0.0, n / FS, 0.01)
    cols = []
    for az_at, dry, delay in sources:
        cols.append(([wrap(az_at(t)) for t in times], activity(dry, delay, times)))
    with open(os.path.join(out_dir, name + ".csv"), "w") as f:
        f.write("time_s" + "".join(f",az{i}_deg,active{i}" for i in range(len(sources))) + "\n")
        for k, t in enumerate(times):
            f.write(f"{t:.2f}" + "".join(f",{a[k]:.3f},{act[k]}" for a, act in cols) + "\n")
    index.append(f"{name},{kind},{rt60},{len(sources)},{dim[0]:.2f}x{dim[1]:.2f}x{dim[2]:.2f}")
    with open(os.path.join(out_dir, name + ".done"), "w") as f:
        f.write(f"v{VERSION}\n")
    print(f"  {name}: {n / FS:.1f} s", file=sys.stderr, flush=True)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="audio data folder with speech/ and noise/")
    ap.add_argument("--device", required=True, help="device TOML with [microphones] positions")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=18)
    args = ap.parse_args()
    digest = f"v{VERSION}"
    manifest = os.path.join(args.out, "manifest.txt")
    if os.path.exists(manifest) and open(manifest).read().strip() == f"scenes {digest} seed {args.seed}":
        print(f"scenes in {args.out} are current ({digest})", file=sys.stderr)
        return
    os.makedirs(args.out, exist_ok=True)
    if os.path.exists(manifest):
        os.remove(manifest)
    rng = np.random.default_rng(args.seed)
    mics_local = mic_positions(args.device)
    index = []

    def room_and_array():
        dim = np.array([rng.uniform(6.0, 8.0), rng.uniform(5.0, 7.0), rng.uniform(2.7, 3.2)])
        centre = np.array([dim[0] / 2 + rng.uniform(-0.3, 0.3), dim[1] / 2 + rng.uniform(-0.3, 0.3), 1.2])
        return dim, centre, mics_local + centre

    def on_circle(centre, r, az):
        a = math.radians(az)
        return np.array([centre[0] + r * math.cos(a), centre[1] + r * math.sin(a), centre[2]])

    variant = 0
    for kind, rt60, rate, count in [("move15", 0.4, 15.0, 3), ("move45", 0.3, 45.0, 4)]:
        for v in range(count):
            dim, centre, mics = room_and_array()
            r = rng.uniform(1.2, 1.8)
            a0 = rng.uniform(-180.0, 180.0)
            sign = 1.0 if v % 2 == 0 else -1.0
            dry = np.concatenate([np.zeros(int(LEAD_S * FS)), speech(args.data, 5.0, variant)])
            az_at = lambda t, a0=a0, s=sign * rate: a0 + s * max(t - LEAD_S, 0.0)  # noqa: E731
            name = f"{kind}_{v}"
            x = None if done(args.out, name) else render_moving(dim, rt60, mics, lambda t: on_circle(centre, r, az_at(t)), dry)
            write_scene(args.out, name, x, [(az_at, dry, r / C)], rng, index, kind, rt60, dim)
            variant += 1

    for v in range(4):
        dim, centre, mics = room_and_array()
        rt60 = 0.3
        a = rng.uniform(-180.0, 180.0)
        b = a + (35.0 if v % 2 == 0 else -35.0)
        r1, r2 = rng.uniform(1.3, 1.8), rng.uniform(1.3, 1.8)
        lag = rng.uniform(0.0, 0.4)
        d1 = np.concatenate([np.zeros(int(LEAD_S * FS)), speech(args.data, 5.0, variant)])
        d2 = np.concatenate([np.zeros(int((LEAD_S + lag) * FS)), speech(args.data, 5.0 - lag, variant + 3)])
        d2 = np.pad(d2, (0, max(len(d1) - len(d2), 0)))[: len(d1)]
        x1 = render_static(dim, rt60, mics, on_circle(centre, r1, a), d1)
        x2 = render_static(dim, rt60, mics, on_circle(centre, r2, b), d2)
        # Equal level at the array over the time both speak.
        x = x1 + x2 * np.sqrt(np.mean(x1[0] ** 2) / np.mean(x2[0] ** 2))
        srcs = [(lambda t, a=a: a, d1, r1 / C), (lambda t, b=b: b, d2, r2 / C)]
        write_scene(args.out, f"two35_{v}", x, srcs, rng, index, "two35", rt60, dim)
        variant += 1

    for v in range(3):
        dim, centre, mics = room_and_array()
        rt60 = 0.3
        # 1.5 to 3.5 degrees past a grid direction: never on it.
        a = wrap(5.0 * rng.integers(-36, 36) + rng.uniform(1.5, 3.5))
        r = rng.uniform(1.3, 2.0)
        dry = np.concatenate([np.zeros(int(LEAD_S * FS)), speech(args.data, 4.0, variant)])
        x = render_static(dim, rt60, mics, on_circle(centre, r, a), dry)
        write_scene(args.out, f"offgrid_{v}", x, [(lambda t, a=a: a, dry, r / C)], rng, index, "offgrid", rt60, dim)
        variant += 1

    noise_rec = [load_mono(os.path.join(args.data, "noise", f)) for f in NOISE_FILES]
    for v in range(3):
        dim, centre, mics = room_and_array()
        rt60 = 0.3
        a = rng.uniform(-180.0, 180.0)
        r = rng.uniform(1.3, 2.0)
        # Noise alone for 3 s first (the noise tracker's window), then the talker.
        lead = 3.0
        dry = np.concatenate([np.zeros(int(lead * FS)), speech(args.data, 4.0, variant)])
        n = len(dry)
        x = render_static(dim, rt60, mics, on_circle(centre, r, a), dry)
        noise = np.zeros_like(x)
        for k in range(16):
            rec = noise_rec[k % 2]
            off = rng.integers(0, len(rec) - n)
            seg = rec[off : off + n]
            seg = seg / np.sqrt(np.mean(seg**2))
            while True:
                p = np.array([rng.uniform(0.3, dim[0] - 0.3), rng.uniform(0.3, dim[1] - 0.3), rng.uniform(0.3, dim[2] - 0.3)])
                if np.linalg.norm(p[:2] - centre[:2]) > 1.0:
                    break
            noise += render_static(dim, rt60, mics, p, seg)
        # SNR over the talker's speech: his image's power where the dry signal is active, against the noise's.
        env = np.convolve(dry**2, np.ones(256) / 256, mode="same")
        talk = env > 0.01 * np.mean(dry[np.abs(dry) > 0] ** 2)
        p_s = np.mean(x[0, talk] ** 2)
        p_n = np.mean(noise[0] ** 2)
        x = x + noise * np.sqrt(p_s / p_n * 10 ** (-5.0 / 10))
        write_scene(args.out, f"noise_{v}", x, [(lambda t, a=a: a, dry, r / C)], rng, index, "noise", rt60, dim)
        variant += 1

    with open(os.path.join(args.out, "index.csv"), "w") as f:
        f.write("name,kind,rt60_s,sources,room_m\n" + "\n".join(index) + "\n")
    with open(manifest, "w") as f:
        f.write(f"scenes {digest} seed {args.seed}\n")


if __name__ == "__main__":
    main()

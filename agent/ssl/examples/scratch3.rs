use af_ssl::synth::*;
use af_ssl::*;
use af_ssl::ctf::CtfBank;
use af_ssl::mixture::*;
use af_ssl::psd::*;
use af_ssl::stft::Stft;
fn main() {
    let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
    let fs = 16000.0;
    let mut src = vec![0.0; 4800];
    src.extend(speech_like(3.5, fs, 5));
    let rate = 30.0;
    let traj = |t: f64| -60.0 + rate * (t - 0.3f64).max(0.0);
    let mut x = moving_plane_wave(&g, traj, &src, fs, 343.0);
    add_sensor_noise(&mut x, 0.03, 41);
    let cfg = SslConfig::default();
    let d = cfg.derive(7).unwrap();
    let mut stft = Stft::new(&cfg, 7);
    let mut psd = PsdTracker::new(&d, 8);
    let mut ctf = CtfBank::new(7, 8, 63, d.forgetting, 1e3);
    let mix = Mixture::new(&cfg, &g);
    let pairs = g.pairs();
    let az = af_ssl::geometry::candidate_azimuths_deg(72);
    let mut feats = Vec::with_capacity(63 * 21);
    let mut fr = 0;
    for t in 0..x[0].len() {
        if !stft.push_sample(|m| x[m][t]) { continue; }
        fr += 1;
        let sp = psd.update(stft.spectrum());
        if psd.in_warmup() || sp < 4 { continue; }
        ctf.begin_frame();
        for k in 0..63 { if psd.class(k) == BinClass::Speech { ctf.set_speech_bin(k, |m, q| psd.phi_ss(k, m, q)); } }
        ctf.update();
        feats.clear();
        for k in 0..63 { if let Some(b) = ctf.first_tap_block(k) { extract_features(b, 7, &pairs, 0.5, k, &mut feats); } }
        // ML direction from the frame's features alone
        let mut best = (f64::NEG_INFINITY, 0);
        for dd in 0..72 {
            let ll: f64 = feats.iter().map(|f| -(f.value - mix.template(f.bin, f.pair, dd)).norm_sqr() / 0.1).sum();
            if ll > best.0 { best = (ll, dd); }
        }
        // also raw phase-based: ML using only low bins
        if fr % 10 == 0 {
            let tt = (fr as f64 * 128.0 + 128.0) / fs;
            println!("t {tt:.2} truth {:6.1} ml {:6.1} nf {}", traj(tt), az[best.1], feats.len());
        }
    }
}

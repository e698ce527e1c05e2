use af_ssl::synth::*;
use af_ssl::*;
fn main() {
    let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
    let fs = 16000.0;
    let mut src = vec![0.0; 4800];
    src.extend(speech_like(3.5, fs, 5));
    let rate: f64 = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(30.0);
    let traj = |t: f64| -60.0 + rate * (t - 0.3).max(0.0);
    let mut x = moving_plane_wave(&g, traj, &src, fs, 343.0);
    add_sensor_noise(&mut x, 0.03, 41);
    let cfg = std::env::var("CFG").map(|s| SslConfig::from_toml_str(&s).unwrap()).unwrap_or_default();
    let mut loc = Localizer::new(g.clone(), cfg).unwrap();
    let ch: Vec<&[f64]> = x.iter().map(|c| c.as_slice()).collect();
    let mut rec = Vec::new();
    loc.push_planar(&ch, |f| {
        if f.time_s > 1.0 { if let Some(p) = f.peaks().first() { rec.push((f.time_s, p.azimuth_deg)); } }
        if std::env::var("V").is_ok() && f.index % 10 == 0 {
            let pk: Vec<String> = f.peaks().iter().map(|p| format!("{:.0}:{:.2}", p.azimuth_deg, p.weight)).collect();
            println!("t {:.2} truth {:6.1} {:?} sp {} nf {} {:?}", f.time_s, traj(f.time_s), f.status, f.speech_bins, f.features, pk);
        }
    }).unwrap();
    let mut best = (f64::INFINITY, 0.0);
    for i in 0..100 { let lag = i as f64 * 0.01; let e: f64 = rec.iter().map(|(t, a)| (a - traj(t - lag)).abs()).sum::<f64>() / rec.len() as f64; if e < best.0 { best = (e, lag); } }
    let raw: f64 = rec.iter().map(|(t, a)| (a - traj(*t)).abs()).sum::<f64>() / rec.len() as f64;
    println!("frames {} raw err {:.2} best lag {:.2} s err {:.2}", rec.len(), raw, best.1, best.0);
}

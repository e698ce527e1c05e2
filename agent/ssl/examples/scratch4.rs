use af_ssl::ctf::CtfBank;
use rustfft::num_complex::Complex64;
fn main() {
    for bins in [8usize, 63] {
        let mut bank = CtfBank::new(7, 8, bins, 0.6, 1e3);
        let mut s = 1u64;
        let mut rnd = || { s ^= s << 13; s ^= s >> 7; s ^= s << 17; (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5 };
        let phis: Vec<Vec<Complex64>> = (0..16).map(|_| (0..56).map(|_| Complex64::new(rnd(), rnd())).collect()).collect();
        let frames = if bins == 8 { 4000 } else { 500 };
        let t = std::time::Instant::now();
        let c0 = cpu();
        for f in 0..frames {
            bank.begin_frame();
            for k in 0..bins { let p = &phis[(f + k) % 16]; bank.set_speech_bin(k, |m, q| p[m * 8 + q]); }
            bank.update();
        }
        let groups = (bins.div_ceil(8) * frames) as f64;
        println!("bins {bins}: {:.1} us wall, {:.1} us cpu per group-update ({})", t.elapsed().as_secs_f64() * 1e6 / groups, (cpu() - c0) * 1e6 / groups, bank.isa_name());
    }
}
fn cpu() -> f64 {
    let s = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
    let f: Vec<&str> = s.rsplit(')').next().unwrap().split_whitespace().collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}

fn main() {
    let cfg = af_ssl::SslConfig::default();
    let g = af_ssl::bench::bench_geometry();
    let secs: f64 = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(5.0);
    let sig = af_ssl::bench::bench_signal(&g, &cfg, secs);
    let r = af_ssl::bench::run(&g, &cfg, &sig).unwrap();
    println!("{r:?}");
}

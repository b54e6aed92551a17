use condex_sim::*;
use condex_sim::collect::Collector;
use condex_camera::CameraIntrinsics;
fn main() {
    let ds: DatasetKind = std::env::args().nth(1).unwrap_or("letters".into()).parse().unwrap();
    let n: u32 = std::env::args().nth(2).map(|s| s.parse().unwrap()).unwrap_or(6);
    let mut cfg = SimConfig::default();
    if let Ok(f) = std::env::var("FORCE") { cfg.gripper.grasp_force_n = f.parse().unwrap(); }
    if let Ok(f) = std::env::var("FMASS") { cfg.gripper.finger_mass_kg = f.parse().unwrap(); }
    if let Ok(f) = std::env::var("ITERS") { cfg.physics.solver_iterations = f.parse().unwrap(); }
    if let Ok(f) = std::env::var("FRIC") { let v: Vec<f64> = f.split(",").map(|x| x.parse().unwrap()).collect(); cfg.letters.friction = [v[0], v[1]]; }
    if let Ok(f) = std::env::var("DENS") { let v: Vec<f64> = f.split(",").map(|x| x.parse().unwrap()).collect(); cfg.letters.density_kg_m3 = [v[0], v[1]]; }
    if let Ok(f) = std::env::var("SHAKE") { cfg.trial.shake_amplitude_m = f.parse().unwrap(); }
    if let Ok(f) = std::env::var("TILT") { cfg.trial.max_tilt_deg = f.parse().unwrap(); }
    let objs = condex_sim::objects::generate(ds, false, Some(n), 0, &cfg);
    let mut col = Collector::new(&cfg, CameraIntrinsics::realsense_640x480());
    let t0 = std::time::Instant::now();
    let (mut tot, mut pos, mut flips, mut ntr) = (0, 0, 0, 0);
    let mut per: std::collections::BTreeMap<String, (u32,u32,u32, u32)> = Default::default();
    let mut reasons: std::collections::BTreeMap<String, u32> = Default::default();
    for (o, _) in &objs {
        let t = col.collect(o);
        let h = col.rerun_homogeneous(o, &t);
        let e = per.entry(o.category.clone()).or_default();
        for (a, b) in t.trials.iter().zip(&h) {
            tot += 1; e.0 += 1; ntr += a.outcome.steps;
            if a.outcome.success() { pos += 1; e.1 += 1; }
            if a.outcome.success() != b.success() { flips += 1; e.2 += 1; }
            *reasons.entry(format!("{:?}", a.outcome.result)).or_default() += 1;
        }
        e.3 += t.candidates as u32;
    }
    let dt = t0.elapsed().as_secs_f64();
    for (c, (n, p, f, cand)) in &per { println!("{c:8} trials {n:4} pos {:.2} flips {:.2} cand/obj {:.0}", *p as f64 / *n as f64, *f as f64 / *n as f64, *cand as f64 / (objs.len() as f64 / per.len() as f64)); }
    println!("overall pos {:.3} flips {:.3}  reasons {:?}", pos as f64 / tot as f64, flips as f64 / tot as f64, reasons);
    println!("{} trials (+ same homogeneous) in {:.1}s -> {:.0} trials/s incl. render+settle; mean steps {:.0}", tot, dt, 2.0 * tot as f64 / dt, ntr as f64 / tot as f64);
}

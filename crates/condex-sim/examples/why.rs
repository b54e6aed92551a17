use condex_sim::*;
use condex_sim::collect::Collector;
use condex_camera::CameraIntrinsics;
fn main() {
    let cfg = SimConfig::default();
    let objs = condex_sim::objects::generate(DatasetKind::Bottles, false, Some(3), 0, &cfg);
    let mut col = Collector::new(&cfg, CameraIntrinsics::realsense_640x480());
    for (o, _) in objs.iter().filter(|(o, _)| o.category == "water") {
        let t = col.collect(o);
        println!("{} mass {:.3} rest z {:.4} top {:.4}", o.name, o.mass_properties().mass_kg, t.world_from_object.translation.z, t.depth.valid_range().unwrap().0);
        for tr in t.trials.iter().take(12) {
            let g = &tr.grasp_in_world;
            println!("  {:?} c=({:+.3},{:+.3},{:.3}) axis=({:+.2},{:+.2}) w={:.3} gap={:.3}", tr.outcome.result, g.center_in_world.x, g.center_in_world.y, g.center_in_world.z, g.axis_in_world.x, g.axis_in_world.y, g.width_m, tr.outcome.closed_gap_m);
        }
    }
}

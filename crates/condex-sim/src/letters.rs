//! The Letters dataset: cubes form bars, bars form ten letter-like shape categories lying
//! flat on the table. Shape varies with the number of cubes per bar; each cube's size,
//! density and friction are drawn independently. Cubes sit on a grid of one pitch per object
//! (edge = pitch x a per-cube fraction), bottoms on the table, so sizes are visible in depth
//! while mass and friction are not.

use crate::config::LettersConfig;
use crate::object::{DatasetKind, ObjectModel, Part, PartShape};
use crate::seeds::{log_uniform, uniform};
use nalgebra::Isometry3;
use rand::{Rng, RngExt};
use std::collections::BTreeSet;

/// The category names, in order; `G` is the most intricate.
pub const CATEGORIES: [&str; 10] = ["I", "L", "T", "U", "H", "F", "E", "Z", "S", "G"];

type Cells = BTreeSet<(i32, i32)>;

fn hbar(cells: &mut Cells, x0: i32, x1: i32, y: i32) {
    for x in x0.min(x1)..=x0.max(x1) {
        cells.insert((x, y));
    }
}

fn vbar(cells: &mut Cells, x: i32, y0: i32, y1: i32) {
    for y in y0.min(y1)..=y0.max(y1) {
        cells.insert((x, y));
    }
}

/// The grid cells (x right, y up) of one instance of `category`; bar lengths are random.
pub fn category_cells<R: Rng + ?Sized>(category: &str, rng: &mut R) -> Option<Cells> {
    let mut c = Cells::new();
    let mut n = |lo: i32, hi: i32| rng.random_range(lo..=hi);
    match category {
        "I" => vbar(&mut c, 0, 0, n(3, 7) - 1),
        "L" => {
            let (h, w) = (n(3, 6), n(2, 5));
            vbar(&mut c, 0, 0, h - 1);
            hbar(&mut c, 0, w - 1, 0);
        }
        "T" => {
            let (half, h) = (n(1, 3), n(2, 5));
            hbar(&mut c, -half, half, h);
            vbar(&mut c, 0, 0, h);
        }
        "U" => {
            let (h, w) = (n(3, 5), n(3, 5));
            vbar(&mut c, 0, 0, h - 1);
            vbar(&mut c, w - 1, 0, h - 1);
            hbar(&mut c, 0, w - 1, 0);
        }
        "H" => {
            let (h, w) = (n(3, 6), n(3, 5));
            vbar(&mut c, 0, 0, h - 1);
            vbar(&mut c, w - 1, 0, h - 1);
            hbar(&mut c, 0, w - 1, (h - 1) / 2);
        }
        "F" => {
            let (h, top, mid) = (n(4, 6), n(2, 4), n(2, 3));
            vbar(&mut c, 0, 0, h - 1);
            hbar(&mut c, 0, top - 1, h - 1);
            hbar(&mut c, 0, mid - 1, (h - 1) / 2);
        }
        "E" => {
            let (half, w) = (n(2, 3), n(2, 4));
            let h = 2 * half + 1;
            vbar(&mut c, 0, 0, h - 1);
            for y in [0, half, h - 1] {
                hbar(&mut c, 0, w - 1, y);
            }
        }
        "Z" => {
            let (w1, h, w2) = (n(2, 4), n(2, 4), n(2, 4));
            hbar(&mut c, 0, w1 - 1, h);
            vbar(&mut c, w1 - 1, 0, h);
            hbar(&mut c, w1 - 1, w1 + w2 - 2, 0);
        }
        "S" => {
            let (w, half) = (n(3, 4), n(2, 3));
            let h = 2 * half;
            hbar(&mut c, 0, w - 1, h);
            vbar(&mut c, 0, half, h);
            hbar(&mut c, 0, w - 1, half);
            vbar(&mut c, w - 1, 0, half);
            hbar(&mut c, 0, w - 1, 0);
        }
        "G" => {
            let (w, h) = (n(4, 5), n(4, 6));
            hbar(&mut c, 0, w - 1, h - 1);
            vbar(&mut c, 0, 0, h - 1);
            hbar(&mut c, 0, w - 1, 0);
            let inner = (h - 1) / 2;
            vbar(&mut c, w - 1, 0, inner);
            hbar(&mut c, w - 2 - n(0, 1), w - 1, inner);
        }
        _ => return None,
    }
    Some(c)
}

/// One Letters instance, drawn from `rng` (seeded by the caller from `seed`).
pub fn generate<R: Rng + ?Sized>(category: &str, instance: u32, seed: u64, config: &LettersConfig, rng: &mut R) -> Option<ObjectModel> {
    let cells = category_cells(category, rng)?;
    let pitch = uniform(rng, config.cell_pitch_m);
    let (min_x, max_x) = (cells.iter().map(|c| c.0).min()?, cells.iter().map(|c| c.0).max()?);
    let (min_y, max_y) = (cells.iter().map(|c| c.1).min()?, cells.iter().map(|c| c.1).max()?);
    let mid_x = (min_x + max_x) as f64 / 2.0;
    let mid_y = (min_y + max_y) as f64 / 2.0;
    let parts = cells
        .iter()
        .enumerate()
        .map(|(i, &(x, y))| {
            let edge = pitch * uniform(rng, config.cube_edge_fraction);
            Part {
                name: format!("cube{i:02}"),
                shape: PartShape::Box { half_extents_m: [edge / 2.0; 3] },
                object_from_part: Isometry3::translation((x as f64 - mid_x) * pitch, (y as f64 - mid_y) * pitch, edge / 2.0),
                density_kg_m3: log_uniform(rng, config.density_kg_m3),
                friction: uniform(rng, config.friction),
            }
        })
        .collect();
    Some(ObjectModel {
        name: format!("letters-{category}-{instance:04}"),
        dataset: DatasetKind::Letters,
        category: category.to_owned(),
        instance,
        seed,
        parts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SimConfig;
    use crate::seeds::rng_for;

    #[test]
    fn every_category_is_one_connected_piece() {
        for cat in CATEGORIES {
            for k in 0..20 {
                let cells = category_cells(cat, &mut rng_for(k, &[cat])).unwrap();
                let start = *cells.iter().next().unwrap();
                let mut seen = BTreeSet::from([start]);
                let mut stack = vec![start];
                while let Some((x, y)) = stack.pop() {
                    for n in [(x + 1, y), (x - 1, y), (x, y + 1), (x, y - 1)] {
                        if cells.contains(&n) && seen.insert(n) {
                            stack.push(n);
                        }
                    }
                }
                assert_eq!(seen.len(), cells.len(), "{cat} instance {k} falls apart");
            }
        }
    }

    #[test]
    fn g_is_the_most_intricate() {
        let mean_cells = |cat: &str| (0..50).map(|k| category_cells(cat, &mut rng_for(k, &[cat])).unwrap().len()).sum::<usize>();
        assert!(mean_cells("G") > mean_cells("I") * 2);
    }

    #[test]
    fn generated_letters_rest_on_the_table_with_ranges_respected() {
        let cfg = SimConfig::default().letters;
        let o = generate("E", 3, 11, &cfg, &mut rng_for(11, &[])).unwrap();
        o.validate().unwrap();
        for p in &o.parts {
            let PartShape::Box { half_extents_m } = p.shape else { panic!("cubes only") };
            assert!((p.object_from_part.translation.z - half_extents_m[2]).abs() < 1e-15);
            assert!((cfg.density_kg_m3[0]..=cfg.density_kg_m3[1]).contains(&p.density_kg_m3));
            assert!((cfg.friction[0]..=cfg.friction[1]).contains(&p.friction));
        }
        assert!(generate("Q", 0, 0, &cfg, &mut rng_for(0, &[])).is_none());
    }
}

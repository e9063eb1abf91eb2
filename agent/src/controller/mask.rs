//! Interaction masks from the segmentation, resolved to an object the way ALFRED's
//! `va_interact` does: the instance with the highest IoU against the mask.

use std::collections::HashMap;

use envs::{ObjectId, Observation};

/// The frame class a plan's object name means: plans name basins by their receptacle.
pub fn frame_class(name: &str) -> String {
    match name.to_ascii_lowercase().as_str() {
        "sink" => "sinkbasin".into(),
        "bathtub" => "bathtubbasin".into(),
        other => other.into(),
    }
}

/// The largest 4-connected region of `class` pixels (any case): one object's mask, as a
/// segmentation model would hand it to the interaction.
pub fn class_mask(obs: &Observation, class: &str) -> Vec<usize> {
    let class = frame_class(class);
    let f = &obs.frame;
    let is_class: Vec<bool> = f
        .instance
        .iter()
        .map(|&i| {
            obs.instances
                .get(i as usize)
                .is_some_and(|x| x.object.is_some() && x.class.eq_ignore_ascii_case(&class))
        })
        .collect();
    let mut seen = vec![false; is_class.len()];
    let mut best: Vec<usize> = Vec::new();
    for start in 0..is_class.len() {
        if !is_class[start] || seen[start] {
            continue;
        }
        let mut region = vec![start];
        seen[start] = true;
        let mut k = 0;
        while k < region.len() {
            let p = region[k];
            k += 1;
            let (x, y) = (p % f.width, p / f.width);
            let mut push = |q: usize| {
                if is_class[q] && !seen[q] {
                    seen[q] = true;
                    region.push(q);
                }
            };
            if x > 0 {
                push(p - 1);
            }
            if x + 1 < f.width {
                push(p + 1);
            }
            if y > 0 {
                push(p - f.width);
            }
            if y + 1 < f.height {
                push(p + f.width);
            }
        }
        if region.len() > best.len() {
            best = region;
        }
    }
    best
}

/// Every visible object of `class` (any case) with its pixel count, largest first.
pub fn class_instances(obs: &Observation, class: &str) -> Vec<(ObjectId, usize)> {
    let class = frame_class(class);
    let mut count: HashMap<u32, usize> = HashMap::new();
    for &i in &obs.frame.instance {
        *count.entry(i).or_default() += 1;
    }
    let mut out: Vec<(ObjectId, usize)> = count
        .into_iter()
        .filter_map(|(i, n)| {
            let inst = obs.instances.get(i as usize)?;
            inst.class
                .eq_ignore_ascii_case(&class)
                .then(|| inst.object.clone())
                .flatten()
                .map(|id| (id, n))
        })
        .collect();
    out.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.as_str().cmp(b.0.as_str())));
    out
}

/// Instances ranked by IoU with `mask` (best first), ties by id.
pub fn resolve(obs: &Observation, mask: &[usize]) -> Vec<(ObjectId, f64)> {
    if mask.is_empty() {
        return Vec::new();
    }
    let f = &obs.frame;
    let mut area: HashMap<u32, usize> = HashMap::new();
    for &i in &f.instance {
        *area.entry(i).or_default() += 1;
    }
    let mut inter: HashMap<u32, usize> = HashMap::new();
    for &p in mask {
        *inter.entry(f.instance[p]).or_default() += 1;
    }
    let mut ranked: Vec<(ObjectId, f64)> = inter
        .into_iter()
        .filter_map(|(inst, n)| {
            let id = obs.instances.get(inst as usize)?.object.clone()?;
            let union = area[&inst] + mask.len() - n;
            Some((id, n as f64 / union as f64))
        })
        .collect();
    ranked.sort_by(|a, b| {
        b.1.total_cmp(&a.1)
            .then_with(|| a.0.as_str().cmp(b.0.as_str()))
    });
    ranked
}

#[cfg(test)]
mod tests {
    use super::*;
    use envs::render::Frame;
    use envs::Instance;

    /// A 6×4 frame: instance 3 (a mug) in columns 0–1, instance 4 (another mug) in columns 3–5,
    /// instance 5 (a cup) in row 0 of columns 3–5, background elsewhere.
    fn frame() -> Observation {
        let (w, h) = (6, 4);
        let mut instance = vec![0u32; w * h];
        for y in 0..h {
            for x in 0..w {
                instance[y * w + x] = match (x, y) {
                    (0..=1, _) => 3,
                    (3..=5, 0) => 5,
                    (3..=5, _) => 4,
                    _ => 0,
                };
            }
        }
        let obj = |id: &str, class: &str| Instance {
            object: Some(ObjectId(id.into())),
            class: class.into(),
        };
        let mut instances = vec![
            Instance {
                object: None,
                class: "Floor".into(),
            };
            3
        ];
        instances.push(obj("Mug|1|0|0", "Mug"));
        instances.push(obj("Mug|2|0|0", "Mug"));
        instances.push(obj("Cup|3|0|0", "Cup"));
        let pose = envs::Pose::default();
        Observation {
            pose,
            camera: pose.camera(),
            frame: Frame {
                width: w,
                height: h,
                rgb: vec![0; w * h * 3],
                depth_m: vec![1.0; w * h],
                instance,
            },
            instances,
        }
    }

    #[test]
    fn the_mask_is_the_largest_region_and_resolves_to_its_instance() {
        let obs = frame();
        let mask = class_mask(&obs, "mug");
        // Mug 2 covers 3×3 = 9 pixels, mug 1 covers 2×4 = 8.
        assert_eq!(mask.len(), 9);
        let ranked = resolve(&obs, &mask);
        assert_eq!(ranked[0].0.as_str(), "Mug|2|0|0");
        assert!((ranked[0].1 - 1.0).abs() < 1e-12);
        assert_eq!(ranked.len(), 1);
    }

    #[test]
    fn a_loose_mask_goes_to_the_best_overlap() {
        let obs = frame();
        // Columns 3–5 of rows 0–1: 3 cup pixels and 3 mug-2 pixels. IoU cup = 3/6, mug 2 = 3/12.
        let mask: Vec<usize> = [3, 4, 5, 9, 10, 11].to_vec();
        let ranked = resolve(&obs, &mask);
        assert_eq!(ranked[0].0.as_str(), "Cup|3|0|0");
        assert!((ranked[0].1 - 0.5).abs() < 1e-12);
        assert!((ranked[1].1 - 0.25).abs() < 1e-12);
        assert!(class_mask(&obs, "Fridge").is_empty());
        assert_eq!(frame_class("Sink"), "sinkbasin");
    }
}

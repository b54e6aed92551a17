//! The networks, the adaptation state, checkpoints and training, on synthetic data whose
//! labels depend on a hidden per-object property, so context is the only way to predict them.

use candle_core::Device;
use condex_dataset::Split;
use condex_model::config::{FULL_TOML, ModelConfig};
use condex_model::train::{Start, error_curve, error_rate, split_validation, train};
use condex_model::{AdaptationState, Method, Model, NetworkConfig, Normalization, ObjectSpan, TrialTable};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

fn norm() -> Normalization {
    Normalization { im_mean: 0.6, im_std: 0.02, pose_mean: 0.6, pose_std: 0.02 }
}

fn tiny() -> NetworkConfig {
    NetworkConfig { conv_filters: 4, fc3: 32, pose_fc: 4, fc4: 32, embedding_dim: 16, encoder_hidden: 32, attention_dim: 0 }
}

/// Objects of 20 trials. A trial's crop shows a step at horizontal offset s in [-1, 1]; its
/// label is (s > 0), inverted on objects whose hidden flag is set (half of them).
fn synthetic(objects: usize, seed: u64) -> TrialTable {
    synthetic_with_trials(objects, seed, 20)
}

/// The same with `trials` trials per object.
fn synthetic_with_trials(objects: usize, seed: u64, trials: usize) -> TrialTable {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut crops, mut depth, mut labels, mut spans) = (vec![], vec![], vec![], vec![]);
    for o in 0..objects {
        let flipped = o % 2 == 1;
        let start = labels.len();
        for _ in 0..trials {
            let s: f32 = rng.random_range(-1.0..1.0);
            let edge = (16.0 + s * 12.0) as usize;
            for _r in 0..32 {
                for c in 0..32 {
                    crops.push(if c < edge { 0.58 } else { 0.62 });
                }
            }
            depth.push(0.6);
            labels.push(((s > 0.0) != flipped) as u8);
        }
        spans.push(ObjectSpan { index: o as u32, category: "syn".into(), split: Split::Train, start, len: trials });
    }
    TrialTable::from_parts(crops, depth, labels, spans, &Device::Cpu).unwrap()
}

#[test]
fn the_full_width_gqcnn_has_about_5_4_million_parameters() {
    let cfg = ModelConfig::from_toml_str(FULL_TOML, Path::new("full.toml")).unwrap();
    let m = Model::new(Method::Dexnet, &cfg.network, norm(), 0, &Device::Cpu).unwrap();
    let n = m.parameter_count();
    assert!((5_300_000..5_600_000).contains(&n), "{n} parameters");
}

#[test]
fn adaptation_is_the_running_mean_and_order_free() {
    let m = Model::new(Method::Condex, &tiny(), norm(), 1, &Device::Cpu).unwrap();
    let table = synthetic(1, 3);
    let rows: Vec<usize> = (0..6).collect();
    let mut one_by_one = AdaptationState::new(&m.net, &Device::Cpu).unwrap();
    assert!(one_by_one.embedding().unwrap().to_vec1::<f32>().unwrap().iter().all(|&v| v == 0.0), "K = 0: r = 0");
    for &r in &rows {
        one_by_one.add_trial(&m.net, table.crop(r), table.depth(r), table.labels[r] == 1).unwrap();
    }
    let mut reversed = AdaptationState::new(&m.net, &Device::Cpu).unwrap();
    for &r in rows.iter().rev() {
        reversed.add_trial(&m.net, table.crop(r), table.depth(r), table.labels[r] == 1).unwrap();
    }
    let mut batch = AdaptationState::new(&m.net, &Device::Cpu).unwrap();
    let crops: Vec<f32> = rows.iter().flat_map(|&r| table.crop(r).to_vec()).collect();
    let depths: Vec<f32> = rows.iter().map(|&r| table.depth(r)).collect();
    let labels: Vec<bool> = rows.iter().map(|&r| table.labels[r] == 1).collect();
    batch.add_trials(&m.net, &crops, &depths, &labels).unwrap();
    let (a, b, c) = (
        one_by_one.embedding().unwrap().to_vec1::<f32>().unwrap(),
        reversed.embedding().unwrap().to_vec1::<f32>().unwrap(),
        batch.embedding().unwrap().to_vec1::<f32>().unwrap(),
    );
    for ((x, y), z) in a.iter().zip(&b).zip(&c) {
        assert!((x - y).abs() < 1e-5 && (x - z).abs() < 1e-5);
    }
    assert_eq!(one_by_one.count(), 6);
    let scores = one_by_one.score(&m.net, &crops, &depths).unwrap();
    assert_eq!(scores.len(), 6);
    assert!(scores.iter().all(|s| (0.0..=1.0).contains(s)));
    one_by_one.reset().unwrap();
    assert_eq!(one_by_one.count(), 0);
}

#[test]
fn checkpoints_round_trip_and_mismatches_name_the_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.safetensors");
    let m = Model::new(Method::Condex, &tiny(), norm(), 2, &Device::Cpu).unwrap();
    m.save(&path, serde_json::json!({"note": "test"})).unwrap();
    let (back, meta) = Model::load(&path, &Device::Cpu).unwrap();
    assert_eq!(meta.method, Method::Condex);
    assert_eq!(meta.normalization, norm());
    let table = synthetic(1, 4);
    let crops: Vec<f32> = (0..5).flat_map(|r| table.crop(r).to_vec()).collect();
    let depths = vec![0.6; 5];
    let s1 = AdaptationState::new(&m.net, &Device::Cpu).unwrap().score(&m.net, &crops, &depths).unwrap();
    let s2 = AdaptationState::new(&back.net, &Device::Cpu).unwrap().score(&back.net, &crops, &depths).unwrap();
    assert_eq!(s1, s2, "bit for bit");

    // A file whose config says one width and whose tensors have another.
    let mut bytes = std::fs::read(&path).unwrap();
    let pattern = b"\\\"fc3\\\":32";
    let at = bytes.windows(pattern.len()).position(|w| w == pattern).expect("the metadata holds the width");
    bytes[at + pattern.len() - 2..at + pattern.len()].copy_from_slice(b"48");
    std::fs::write(&path, &bytes).unwrap();
    let e = Model::load(&path, &Device::Cpu).err().unwrap().to_string();
    // In name order the first tensor whose shape depends on fc3 is the encoder's first layer
    // (input fc3 + pose_fc + 1 = 32 + 4 + 1 in the file, 48 + 4 + 1 expected).
    assert!(e.contains("m.safetensors") && e.contains("tensor `enc1.weight`") && e.contains("[32, 37]") && e.contains("[32, 53]"), "{e}");

    // A diverged checkpoint: a NaN weight is refused at load, naming the tensor.
    let mut diverged = Model::new(Method::Dexnet, &tiny(), norm(), 0, &Device::Cpu).unwrap();
    let mut weights = vec![0.1f32; 64];
    weights[5] = f32::NAN;
    diverged.vars.set_one("fc5.weight", candle_core::Tensor::from_vec(weights, (2, 32), &Device::Cpu).unwrap()).unwrap();
    diverged.save(&path, serde_json::json!({})).unwrap();
    let e = Model::load(&path, &Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("m.safetensors") && e.contains("tensor `fc5.weight` holds NaN at element 5"), "{e}");

    // Not a checkpoint at all.
    std::fs::write(&path, b"not a checkpoint").unwrap();
    let e = Model::load(&path, &Device::Cpu).err().unwrap().to_string();
    assert!(e.contains("m.safetensors"), "{e}");
}

/// A ConDex warm-started from a DexNet scores exactly as the DexNet does without context (the
/// task embedding's fc4 inputs start at zero), takes its normalization, and moves once it has
/// trials; a source of another width is an error naming the tensor and both shapes.
#[test]
fn a_warm_started_condex_scores_as_its_dexnet_without_context() {
    let other_norm = Normalization { im_mean: 0.5, im_std: 0.03, pose_mean: 0.55, pose_std: 0.01 };
    let dexnet = Model::new(Method::Dexnet, &tiny(), other_norm, 5, &Device::Cpu).unwrap();
    let mut condex = Model::new(Method::Condex, &tiny(), norm(), 6, &Device::Cpu).unwrap();
    let copied = condex.warm_start_from(&dexnet).unwrap();
    assert!(copied.contains(&"fc4.weight".to_string()) && copied.contains(&"conv1_2.weight".to_string()), "{copied:?}");
    assert!(!copied.iter().any(|n| n.starts_with("enc")), "the encoder keeps its fresh weights: {copied:?}");
    assert_eq!(condex.net.normalization, other_norm);
    let table = synthetic(1, 8);
    let crops: Vec<f32> = (0..8).flat_map(|r| table.crop(r).to_vec()).collect();
    let depths = vec![0.6; 8];
    let d = AdaptationState::new(&dexnet.net, &Device::Cpu).unwrap().score(&dexnet.net, &crops, &depths).unwrap();
    let mut state = AdaptationState::new(&condex.net, &Device::Cpu).unwrap();
    let c = state.score(&condex.net, &crops, &depths).unwrap();
    for (x, y) in d.iter().zip(&c) {
        assert!((x - y).abs() < 1e-6, "{d:?} vs {c:?}");
    }
    // The encoder is fresh, so with context its r is nonzero; the r inputs of fc4 are zero,
    // so the scores only move once training has moved them: here they still equal DexNet's.
    state.add_trial(&condex.net, table.crop(0), table.depth(0), true).unwrap();
    assert!(state.embedding().unwrap().to_vec1::<f32>().unwrap().iter().any(|&v| v != 0.0));

    let wider = NetworkConfig { fc3: 48, ..tiny() };
    let mut other = Model::new(Method::Condex, &wider, norm(), 6, &Device::Cpu).unwrap();
    let conv = |m: &Model| m.vars.data().lock().unwrap()["conv1_1.weight"].as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let before = conv(&other);
    let e = other.warm_start_from(&dexnet).unwrap_err().to_string();
    assert!(e.contains("`fc3.bias`") && e.contains("[32]") && e.contains("[48]"), "{e}");
    assert_eq!(conv(&other), before, "a failed warm start copies nothing");
    assert_eq!(other.net.normalization, norm());
}

#[test]
fn a_nan_loss_stops_training_and_keeps_the_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("best.safetensors");
    std::fs::write(&out, b"previous good checkpoint").unwrap();
    let table = synthetic(8, 5);
    let cfg = ModelConfig { network: tiny(), ..ModelConfig::default() };
    // NaN inputs would not do: ReLU maps NaN to 0. A NaN in the last layer reaches the loss.
    let mut model = Model::new(Method::Dexnet, &tiny(), norm(), 0, &Device::Cpu).unwrap();
    let nan = candle_core::Tensor::full(f32::NAN, (2, 32), &Device::Cpu).unwrap();
    model.vars.set_one("fc5.weight", &nan).unwrap();
    let e = train(&table, Method::Dexnet, &cfg, &out, Start::Resume { model, step: 0 }, serde_json::Value::Null, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("NaN") && e.contains("step 1") && e.contains("unchanged"), "{e}");
    assert_eq!(std::fs::read(&out).unwrap(), b"previous good checkpoint");
}

#[test]
fn a_validation_that_cannot_be_scored_and_a_run_that_saves_nothing_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("best.safetensors");
    let mut cfg = ModelConfig { network: tiny(), ..ModelConfig::default() };
    cfg.training.max_steps = 2;
    // 8 trials an object: ConDex's validation (contexts of up to 10) has nothing to score.
    let few = synthetic_with_trials(40, 3, 8);
    let e = train(&few, Method::Condex, &cfg, &out, Start::Fresh, serde_json::Value::Null, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("no validation object has more than 8 trials") && e.contains("needs at least 11"), "{e}");
    assert!(!out.exists(), "nothing was written");
    // A resume past training.max_steps trains nothing: an error, not "wrote".
    let table = synthetic(40, 4);
    let model = Model::new(Method::Dexnet, &tiny(), norm(), 0, &Device::Cpu).unwrap();
    let e = train(&table, Method::Dexnet, &cfg, &out, Start::Resume { model, step: 5 }, serde_json::Value::Null, &mut |_| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("nothing was trained or saved") && e.contains("step 5"), "{e}");
    assert!(!out.exists());
    // A step that blows the weights up while its loss was still finite: never saved.
    let mut wild = cfg.clone();
    (wild.training.learning_rate, wild.training.eval_every, wild.training.max_steps) = (1e30, 1, 3);
    let e = train(&table, Method::Dexnet, &wild, &out, Start::Fresh, serde_json::Value::Null, &mut |_| {}).unwrap_err().to_string();
    assert!(e.contains("became NaN or infinite") || e.contains("the loss became"), "{e}");
    // What was saved before, if anything, is a checkpoint of finite weights (load refuses others).
    if out.exists() {
        Model::load(&out, &Device::Cpu).unwrap();
    }
}

/// The tiny network's schedule for the hidden-flag objects: 100 steps of 8 objects.
fn hidden_flag_training() -> ModelConfig {
    let mut cfg = ModelConfig { network: tiny(), ..ModelConfig::default() };
    cfg.training.max_steps = 100;
    cfg.training.eval_every = 50;
    cfg.training.patience = 100;
    cfg.training.batch_objects = 8;
    cfg.training.batch_samples = 128;
    cfg.training.max_context = 10;
    cfg.training.learning_rate = 0.003;
    cfg
}

/// Half the objects invert the rule: without context no model beats ~50% error; ConDex with
/// context learns which kind of object it faces.
#[test]
fn condex_uses_context_where_dexnet_cannot() {
    let table = synthetic(64, 7);
    let dir = tempfile::tempdir().unwrap();
    let cfg = hidden_flag_training();
    let condex = dir.path().join("condex.safetensors");
    let dexnet = dir.path().join("dexnet.safetensors");
    train(&table, Method::Condex, &cfg, &condex, Start::Fresh, serde_json::Value::Null, &mut |_| {}).unwrap();
    train(&table, Method::Dexnet, &cfg, &dexnet, Start::Fresh, serde_json::Value::Null, &mut |_| {}).unwrap();
    let (c, _) = Model::load(&condex, &Device::Cpu).unwrap();
    let (d, _) = Model::load(&dexnet, &Device::Cpu).unwrap();
    let held_out = synthetic(40, 99);
    let objects: Vec<&ObjectSpan> = held_out.objects.iter().collect();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let c10 = error_rate(&c.net, &held_out, &objects, 10, 4, &mut rng).unwrap();
    let c0 = error_rate(&c.net, &held_out, &objects, 0, 1, &mut rng).unwrap();
    let d0 = error_rate(&d.net, &held_out, &objects, 0, 1, &mut rng).unwrap();
    eprintln!("condex K=10 {c10:.3}, condex K=0 {c0:.3}, dexnet {d0:.3}");
    assert!(d0 > 0.35, "dexnet cannot know the hidden flag: {d0}");
    assert!(c10 < 0.2, "condex with 10 context trials: {c10}");
    assert!(c10 < c0 - 0.15, "context helps: {c0} -> {c10}");
    let (tr, val) = split_validation(&table, 0, 0.05);
    assert_eq!(tr.len() + val.len(), 64);
    // The evaluation's curve: DexNet flat, ConDex falling with context, and at K = 0 both
    // measures agree exactly (no context draw is random).
    let ks = [0, 5, 10];
    let cc = error_curve(&c.net, &held_out, &objects, &ks, 4, &mut rng, &mut |_| {}).unwrap();
    let dc = error_curve(&d.net, &held_out, &objects, &ks, 4, &mut rng, &mut |_| {}).unwrap();
    assert_eq!(dc[0], d0);
    assert!(dc.iter().all(|&e| (e - dc[0]).abs() < 0.03), "dexnet is flat: {dc:?}");
    assert!((cc[0] - c0).abs() < 1e-12, "{cc:?} vs {c0}");
    assert!(cc[2] < cc[0] - 0.15, "{cc:?}");
}

/// IGML adapts its head to the context by gradient steps: on the same hidden-flag objects it
/// must learn which kind it faces from 10 trials, and its checkpoint keeps the inner loop.
#[test]
fn igml_adapts_to_context_by_gradient_steps() {
    let table = synthetic(64, 7);
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = hidden_flag_training();
    cfg.igml.inner_lr = 0.5;
    let path = dir.path().join("igml.safetensors");
    train(&table, Method::Igml, &cfg, &path, Start::Fresh, serde_json::Value::Null, &mut |_| {}).unwrap();
    let (m, meta) = Model::load(&path, &Device::Cpu).unwrap();
    assert_eq!(meta.method, Method::Igml);
    assert_eq!(meta.igml.as_ref(), Some(&cfg.igml));
    assert_eq!(m.net.igml, cfg.igml);
    let held_out = synthetic(40, 99);
    let objects: Vec<&ObjectSpan> = held_out.objects.iter().collect();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let curve = error_curve(&m.net, &held_out, &objects, &[0, 10], 4, &mut rng, &mut |_| {}).unwrap();
    eprintln!("igml K=0 {:.3}, K=10 {:.3}", curve[0], curve[1]);
    assert!(curve[0] > 0.35, "without context IGML cannot know the flag: {curve:?}");
    assert!(curve[1] < curve[0] - 0.1, "context helps IGML: {curve:?}");

    // The planner's state: trials change its scores, and a reset forgets the object.
    let rows: Vec<usize> = (0..10).collect();
    let mut state = AdaptationState::new(&m.net, &Device::Cpu).unwrap();
    let crops: Vec<f32> = (10..20).flat_map(|r| held_out.crop(r).to_vec()).collect();
    let depths = vec![0.6; 10];
    let before = state.score(&m.net, &crops, &depths).unwrap();
    for &r in &rows {
        state.add_trial(&m.net, held_out.crop(r), held_out.depth(r), held_out.labels[r] == 1).unwrap();
    }
    let after = state.score(&m.net, &crops, &depths).unwrap();
    assert_ne!(before, after, "the trials changed the scores");
    state.reset().unwrap();
    assert_eq!(state.score(&m.net, &crops, &depths).unwrap(), before);
}

/// Objects of 20 trials with distinct crops (a corner at a random position) and depths, each
/// trial's label a coin flip: nothing but having seen that very trial predicts it.
fn coin_flips(objects: usize, seed: u64) -> TrialTable {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut crops, mut depth, mut labels, mut spans) = (vec![], vec![], vec![], vec![]);
    for o in 0..objects {
        let start = labels.len();
        for _ in 0..20 {
            let (er, ec) = (rng.random_range(4..28usize), rng.random_range(4..28usize));
            for r in 0..32 {
                for c in 0..32 {
                    crops.push(if r < er && c < ec { 0.58 } else { 0.62 });
                }
            }
            depth.push(rng.random_range(0.58..0.62));
            labels.push(rng.random_bool(0.5) as u8);
        }
        spans.push(ObjectSpan { index: o as u32, category: "coin".into(), split: Split::Train, start, len: 20 });
    }
    TrialTable::from_parts(crops, depth, labels, spans, &Device::Cpu).unwrap()
}

/// The mean r of a few trials cannot say which of them failed; the decoder's attention
/// (`network.attention_dim`) can. Trained with the context among the targets, as the CNP
/// paper does, an attentive ConDex recalls the outcome of a grasp it has in its context
/// and still knows nothing of the others; the paper's mean-only ConDex recalls far less.
#[test]
fn the_attentive_decoder_recalls_the_trials_in_its_context() {
    let table = coin_flips(64, 11);
    let held_out = coin_flips(30, 12);
    let dir = tempfile::tempdir().unwrap();
    let mut recall = Vec::new();
    for attention_dim in [0, 16] {
        let mut cfg = hidden_flag_training();
        cfg.network.attention_dim = attention_dim;
        cfg.training.max_context = 6;
        cfg.training.max_steps = 150;
        // The validation error scores unseen trials only (coin flips here): one evaluation at
        // the end, so the checkpoint is the trained network, not a lucky early one.
        cfg.training.eval_every = 150;
        cfg.training.targets_include_context = true;
        let path = dir.path().join(format!("condex-{attention_dim}.safetensors"));
        train(&table, Method::Condex, &cfg, &path, Start::Fresh, serde_json::Value::Null, &mut |_| {}).unwrap();
        let (m, meta) = Model::load(&path, &Device::Cpu).unwrap();
        assert_eq!(meta.network.attention_dim, attention_dim, "the checkpoint keeps the attention width");
        let (mut hits, mut tries, mut others) = (0, 0, Vec::new());
        for o in &held_out.objects {
            let rows: Vec<usize> = (o.start..o.start + o.len).collect();
            let crops: Vec<f32> = rows.iter().flat_map(|&r| held_out.crop(r).to_vec()).collect();
            let depths: Vec<f32> = rows.iter().map(|&r| held_out.depth(r)).collect();
            let mut state = AdaptationState::new(&m.net, &Device::Cpu).unwrap();
            for &r in &rows[..4] {
                state.add_trial(&m.net, held_out.crop(r), held_out.depth(r), held_out.labels[r] == 1).unwrap();
            }
            let scores = state.score(&m.net, &crops, &depths).unwrap();
            for (i, &r) in rows[..4].iter().enumerate() {
                hits += ((scores[i] >= 0.5) == (held_out.labels[r] == 1)) as usize;
                tries += 1;
            }
            others.extend(rows[4..].iter().map(|&r| ((scores[r - o.start] >= 0.5) == (held_out.labels[r] == 1)) as usize as f64));
        }
        let unseen = others.iter().sum::<f64>() / others.len() as f64;
        eprintln!("attention {attention_dim}: recalls {hits} of {tries} context outcomes; unseen trials right {unseen:.2}");
        assert!((0.35..0.65).contains(&unseen), "an unseen coin flip cannot be predicted: {unseen}");
        recall.push(hits as f64 / tries as f64);
    }
    assert!(recall[1] > 0.85, "the attentive decoder recalls its context: {recall:?}");
    assert!(recall[1] > recall[0] + 0.1, "and far better than the mean r: {recall:?}");
}

//! Dataset manifests: any bytes as `manifest.json` beside one valid shard, opened and read to
//! its rows or a named error (never a path outside the dataset, never a panic).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("condex-fuzz-manifest-{}", std::process::id()));
    let shards = dir.join("shards");
    if !shards.join("shard-00000.safetensors").exists() {
        let _ = std::fs::create_dir_all(&shards);
        let seed = include_bytes!("../corpus/shard/two-rows-checked.safetensors");
        std::fs::write(shards.join("shard-00000.safetensors"), seed).unwrap();
    }
    std::fs::write(dir.join("manifest.json"), data).unwrap();
    if let Ok(d) = condex_dataset::Dataset::open(&dir) {
        let _ = d.rows();
    }
});

//! Dataset shards: any bytes as a shard file, to its data or a named error, allocating no more
//! than the file's own size says.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let dir = std::env::temp_dir().join(format!("condex-fuzz-shard-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join("shard.safetensors");
    std::fs::write(&path, data).unwrap();
    let _ = condex_dataset::read_shard(&path);
});

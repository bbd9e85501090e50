//! Regression test: an ETA forward pass reads no file.
//!
//! candle-core 0.11.1 asks `num_cpus::get_physical()` for the thread count of every CPU
//! matmul, and the crates.io `num_cpus` parses `/proc/cpuinfo` on each call: a default day
//! read it 5 899 times, a fifth of the day's wall time. The workspace patches `num_cpus`
//! to compute the count once (vendor/README.md). This test counts the bytes the process
//! reads (`rchar` of `/proc/self/io`, which counts reads of /proc files too) across many
//! forward passes; it is alone in its binary so no other test reads meanwhile.

mod common;

#[cfg(target_os = "linux")]
#[test]
fn eta_forward_passes_read_no_files_after_the_first() {
    use movi_models::eta::EtaModel;
    use std::path::Path;

    fn bytes_read() -> u64 {
        let io = std::fs::read_to_string("/proc/self/io").expect("/proc/self/io on Linux");
        io.lines()
            .find_map(|l| l.strip_prefix("rchar: "))
            .and_then(|v| v.trim().parse().ok())
            .expect("an rchar line")
    }

    let model = EtaModel::load(Path::new("assets/models/eta-synthetic.safetensors")).unwrap();
    let rows = common::eta_rows(200);
    // The first pass may read whatever it reads once (the core count, candle's pool).
    let first = model.predict_minutes(&rows).unwrap();
    let before = bytes_read();
    for _ in 0..50 {
        assert_eq!(model.predict_minutes(&rows).unwrap(), first);
    }
    // Two reads of /proc/self/io (a few hundred bytes each) and nothing else; one read of
    // /proc/cpuinfo per matmul would be 150 reads of at least a kilobyte each.
    let read = bytes_read() - before;
    assert!(
        read < 4096,
        "50 ETA forward passes read {read} bytes from files: is num_cpus unpatched?"
    );
}

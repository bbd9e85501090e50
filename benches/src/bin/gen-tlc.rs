//! `cargo run --release -p movi-benches --bin gen-tlc -- FILE ROWS`: writes a TLC-format
//! CSV of ROWS rows (11 000 000 ≈ a whole month, 1.7 GB) for ingest measurements.

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 3 {
        eprintln!("usage: gen-tlc FILE ROWS");
        std::process::exit(2);
    }
    let rows: u64 = args[2].parse().unwrap_or_else(|_| {
        eprintln!("ROWS must be a whole number, got `{}`", args[2]);
        std::process::exit(2);
    });
    if let Err(e) = movi_benches::tlc_gen::write_tlc_csv(std::path::Path::new(&args[1]), rows) {
        eprintln!("{}: {e}", args[1]);
        std::process::exit(1);
    }
}

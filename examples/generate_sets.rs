//! Generates (or checks) the shipped BMC-optimised sample-set tables in `data/optimized/`.
//!
//! ```text
//! cargo run --release --example generate_sets               # regenerate all tables
//! cargo run --release --example generate_sets -- --check    # regenerate in memory, compare bit for bit
//! ```
//!
//! Recipe: `adaptive_bmc::design::TableSpec::shipped(ℓ)` for ℓ ∈ {0.25, 0.35, 0.5} — diffuse
//! measure (albedo 1), SE kernel with σf² = 1, noise ratio η = 1e-6, sets n ∈ {10, 20, 30, 40,
//! 70, 80}, level pairs 10+10, 10+30, 10+70, 40+40; L-BFGS (800 iterations, memory 12) from the
//! starts Fibonacci, Owen-Sobol (seed 1, cosine map), random (seed 1, uniform map) and greedy
//! (4096 Fibonacci candidates); level 2 also by π rotation, best rotation (720-angle grid +
//! golden section), greedy and joint optimisation. Every parameter is also written in the
//! `param` lines of each file. Each table is computed single-threaded and deterministically; the
//! three tables run on parallel threads (independent, so the output does not depend on timing).

use std::path::PathBuf;
use std::time::Instant;

use adaptive_bmc::design::{TableSpec, SHIPPED_FILES, SHIPPED_LENGTH_SCALES};

fn main() {
    let check = std::env::args().any(|a| a == "--check");
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("data/optimized");
    let t0 = Instant::now();
    let texts: Vec<String> = std::thread::scope(|s| {
        let handles: Vec<_> = SHIPPED_LENGTH_SCALES
            .iter()
            .map(|&l| {
                s.spawn(move || {
                    let table = TableSpec::shipped(l)
                        .generate(|msg| eprintln!("[{:7.1}s] {msg}", t0.elapsed().as_secs_f64()))
                        .expect("generation failed");
                    table.to_text()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().expect("thread"))
            .collect()
    });
    let mut ok = true;
    for ((name, shipped), text) in SHIPPED_FILES.iter().zip(&texts) {
        let path = dir.join(name);
        if check {
            let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
            let same = on_disk == *text && *shipped == text.as_str();
            println!("{name}: {}", if same { "identical" } else { "DIFFERS" });
            ok &= same;
        } else {
            std::fs::create_dir_all(&dir).expect("create data/optimized");
            std::fs::write(&path, text).expect("write table");
            println!("wrote {}", path.display());
        }
    }
    println!("total {:.1}s", t0.elapsed().as_secs_f64());
    if !ok {
        std::process::exit(1);
    }
}

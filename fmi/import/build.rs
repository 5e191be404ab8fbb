//! The FMU's logger is a C variadic function, which stable Rust cannot define: a few lines of
//! C format each call into one string and hand it to Rust (`src/logger.c`).
fn main() {
    println!("cargo:rerun-if-changed=src/logger.c");
    cc::Build::new()
        .file("src/logger.c")
        .warnings(true)
        .compile("cosim_fmi2_logger");
}

//! Builds the one piece of C in cusp: the FMI 2.0 logger callback, which is variadic
//! (src/coupling/c/fmi2_logger.c).

fn main() {
    println!("cargo:rerun-if-changed=src/coupling/c/fmi2_logger.c");
    cc::Build::new().file("src/coupling/c/fmi2_logger.c").warnings(true).compile("cusp_fmi2_logger");
}

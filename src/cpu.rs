//! What this CPU can run, asked once at run time (std caches the answer): one binary runs
//! everywhere and takes the vector builds of the hot loops where they exist.

/// Whether the CPU has AVX2 (the multigrid's sweep and operator planes).
pub fn avx2_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Whether the CPU has AVX2 and FMA (the marker operators' vector kernels).
pub fn fma_available() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        avx2_available() && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

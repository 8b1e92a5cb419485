//! # Memory: what a run will take, what the machine has, what was used
//!
//! Every scene estimates the memory its build implies before it allocates anything large
//! (`cusp::scene::budget`), an svZeroD model the states it will keep; this module holds the
//! machine's side of that check:
//!
//! - [`available`]: the memory this process may still take — the smaller of the kernel's
//!   `MemAvailable` (`/proc/meminfo`) and the address-space limit (`RLIMIT_AS`, `ulimit -v`)
//!   less what the process already maps;
//! - [`check_fits`]: refuses an estimate that does not fit, naming both figures;
//! - [`peak_rss`]: the kernel's high-water mark of the resident set (`VmHWM`).
//!
//! Sizes are bytes (`u64`); [`Bytes`] prints them at three significant figures.

/// A size in bytes, printed at three significant figures in B, kB, MB, GB, TB, PB (powers of 10).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub struct Bytes(pub f64);

impl std::fmt::Display for Bytes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let b = self.0;
        if b < 1e3 {
            return write!(f, "{b:.0} B");
        }
        if b >= 1e21 {
            return write!(f, "{b:.2e} B");
        }
        let units = ["kB", "MB", "GB", "TB", "PB", "EB"];
        let e = ((b.log10() / 3.0).floor() as usize).clamp(1, units.len());
        let v = b / 1e3f64.powi(e as i32);
        let digits = if v >= 100.0 { 0 } else if v >= 10.0 { 1 } else { 2 };
        write!(f, "{v:.digits$} {}", units[e - 1])
    }
}

/// What this process may still allocate.
#[derive(Debug, Clone, Copy)]
pub struct Available {
    /// The kernel's estimate of memory available without swapping (`MemAvailable`).
    pub system: Option<u64>,
    /// The address-space limit (`RLIMIT_AS`) less what the process maps now, if limited.
    pub address_space: Option<u64>,
}

impl Available {
    /// The binding figure, and which it is.
    pub fn binding(&self) -> Option<(u64, &'static str)> {
        match (self.system, self.address_space) {
            (Some(s), Some(a)) if a < s => Some((a, "under this process's address-space limit (ulimit -v)")),
            (Some(s), _) => Some((s, "available on this machine")),
            (None, Some(a)) => Some((a, "under this process's address-space limit (ulimit -v)")),
            (None, None) => None,
        }
    }
}

/// The memory this process may still take (module doc). Figures the platform does not give
/// are `None`.
pub fn available() -> Available {
    let system = std::fs::read_to_string("/proc/meminfo").ok().and_then(|t| kib_field(&t, "MemAvailable:"));
    let address_space = address_space_left();
    Available { system, address_space }
}

/// The kernel's peak resident set of this process (`VmHWM`), if the platform gives it.
pub fn peak_rss() -> Option<u64> {
    std::fs::read_to_string("/proc/self/status").ok().and_then(|t| kib_field(&t, "VmHWM:"))
}

/// A `NAME:   1234 kB` line of a /proc file, in bytes.
fn kib_field(text: &str, name: &str) -> Option<u64> {
    let line = text.lines().find(|l| l.starts_with(name))?;
    let kib: u64 = line[name.len()..].split_whitespace().next()?.parse().ok()?;
    Some(kib * 1024)
}

fn address_space_left() -> Option<u64> {
    let mut lim = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit writes the struct it is given.
    if unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut lim) } != 0 || lim.rlim_cur == libc::RLIM_INFINITY {
        return None;
    }
    let mapped = std::fs::read_to_string("/proc/self/status").ok().and_then(|t| kib_field(&t, "VmSize:")).unwrap_or(0);
    Some((lim.rlim_cur as u64).saturating_sub(mapped))
}

/// Free bytes on the file system that holds `path` (its nearest existing ancestor), for the
/// budget of a run's outputs.
pub fn disk_free(path: &std::path::Path) -> Option<u64> {
    let mut p = if path.as_os_str().is_empty() { std::path::Path::new(".") } else { path };
    while !p.exists() {
        p = p.parent().filter(|q| !q.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    }
    let c = std::ffi::CString::new(p.as_os_str().as_encoded_bytes()).ok()?;
    // SAFETY: an all-zero statvfs is a valid value of this plain C struct; statvfs writes it.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a NUL-terminated path and `st` a live struct.
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return None;
    }
    Some(st.f_bavail as u64 * st.f_frsize as u64)
}

/// Share of the available memory a run may plan to take: the rest is left to the operating
/// system, the page cache of the outputs and other processes.
pub const USABLE_SHARE: f64 = 0.9;

/// `Err` with a message naming `what`, its estimate and the machine's figure when `bytes` does
/// not fit in [`USABLE_SHARE`] of [`available`].
pub fn check_fits(what: &str, bytes: u64) -> std::result::Result<(), String> {
    check_fits_in(what, bytes, &available())
}

/// [`check_fits`] against given figures.
pub fn check_fits_in(what: &str, bytes: u64, avail: &Available) -> std::result::Result<(), String> {
    let Some((have, which)) = avail.binding() else { return Ok(()) };
    let usable = (have as f64 * USABLE_SHARE) as u64;
    if bytes > usable {
        return Err(format!(
            "{what} needs about {} of memory, but {} is {which} ({} of it usable for a run); make it smaller or run it on a larger machine",
            Bytes(bytes as f64),
            Bytes(have as f64),
            Bytes(usable as f64)
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bytes_print_at_three_figures() {
        for (b, s) in [(0.0, "0 B"), (999.0, "999 B"), (1000.0, "1.00 kB"), (1_234_567.0, "1.23 MB"), (45_600_000_000.0, "45.6 GB"), (2e14, "200 TB"), (1.61e20, "161 EB"), (3e22, "3.00e22 B")] {
            assert_eq!(Bytes(b).to_string(), s);
        }
    }

    #[test]
    fn an_estimate_over_the_usable_share_is_refused_with_both_figures() {
        let a = Available { system: Some(10_000_000_000), address_space: None };
        assert!(check_fits_in("the grid", 8_900_000_000, &a).is_ok());
        let e = check_fits_in("the grid", 9_100_000_000, &a).unwrap_err();
        assert!(e.contains("the grid needs about 9.10 GB") && e.contains("10.0 GB is available on this machine"), "{e}");
        let limited = Available { system: Some(10_000_000_000), address_space: Some(1_000_000_000) };
        let e = check_fits_in("the grid", 2_000_000_000, &limited).unwrap_err();
        assert!(e.contains("ulimit -v"), "{e}");
        assert!(check_fits_in("anything", u64::MAX, &Available { system: None, address_space: None }).is_ok());
    }

    #[test]
    fn this_machine_reports_its_available_memory() {
        let a = available();
        if cfg!(target_os = "linux") {
            assert!(a.system.is_some_and(|b| b > 1 << 20), "{a:?}");
            assert!(peak_rss().is_some_and(|b| b > 0));
        }
    }
}

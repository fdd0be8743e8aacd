//! One robot binary for both Raspberry Pi OS releases: ALSA's two calls that carry a `time_t`.
//!
//! Raspberry Pi OS bookworm's armhf libasound (`libasound2`) has a 32-bit `time_t`; trixie's
//! (`libasound2t64`, Debian's 64-bit `time_t` transition) has a 64-bit one, under the same
//! soname and the same symbol names. Of the ALSA calls this binary makes (cpal's capture and
//! playback; `cross/build-arm.sh` lists its imports and fails if one of them carries a
//! time), two take a `struct timespec`:
//! `snd_pcm_status_get_htstamp` and `snd_pcm_status_get_trigger_htstamp`, which cpal calls
//! for every capture chunk. The Rust side (alsa-sys, libc) passes the 8-byte 32-bit layout
//! `{i32 tv_sec; i32 tv_nsec}`; trixie's library writes 16 bytes `{i64 tv_sec; i32 tv_nsec;
//! pad}` into it: past the end of the caller's stack slot, and with the seconds' high word
//! read as nanoseconds.
//!
//! Rather than a build per release, the binary defines both calls itself (32-bit ARM glibc builds
//! with the `alsa` feature), so the linker binds cpal's calls to them, and they call the library's
//! through [`narrow`]: the library's call writes
//! into a 16-byte, 8-aligned buffer whose third word starts as [`UNWRITTEN`]; a 32-bit library
//! writes only the first two words, a 64-bit one writes its nanoseconds (always below 10⁹)
//! into the third, so the layout is told apart on every call and handed on in the caller's
//! layout. Input: the raw words the library wrote. Output: the caller's 32-bit timespec.

/// The third word's value before the call: never a valid `tv_nsec`.
pub const UNWRITTEN: u32 = u32::MAX;

/// `struct timespec` as the Rust side of a 32-bit ARM glibc build has it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Timespec32 {
    pub tv_sec: i32,
    pub tv_nsec: i32,
}

/// Room for either library's `struct timespec`, aligned as the 64-bit one is.
#[repr(C, align(8))]
pub struct RawTimespec(pub [u32; 4]);

impl RawTimespec {
    pub fn unwritten() -> RawTimespec {
        RawTimespec([0, 0, UNWRITTEN, UNWRITTEN])
    }
}

/// The caller's timespec from what either library wrote (little-endian words). Seconds past
/// 2038 do not fit the caller's `i32` and saturate; cpal only differences two timestamps.
pub fn narrow(raw: &RawTimespec) -> Timespec32 {
    let [first, second, third, _padding] = raw.0;
    if third == UNWRITTEN {
        Timespec32 {
            tv_sec: first as i32,
            tv_nsec: second as i32,
        }
    } else {
        let seconds = (u64::from(second) << 32 | u64::from(first)) as i64;
        Timespec32 {
            tv_sec: seconds.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32,
            tv_nsec: third as i32,
        }
    }
}

/// The calls themselves, defined in the binary under ALSA's own names: the linker takes a definition
/// in the program's objects over the shared library's, so cpal's calls (and any other in the
/// binary) land here, and each reaches libasound's function through `dlsym(RTLD_NEXT)`, looked up
/// once. Only on 32-bit ARM glibc with `alsa`: elsewhere `time_t` has one width.
#[cfg(all(feature = "alsa", target_arch = "arm", target_env = "gnu"))]
mod interposed {
    use super::{narrow, RawTimespec, Timespec32};
    use std::ffi::{c_void, CStr};
    use std::sync::atomic::{AtomicPtr, Ordering};

    type TimespecCall = unsafe extern "C" fn(*const c_void, *mut RawTimespec);

    /// libasound's `name`, found once and kept in `cache`; `None` if the library lacks it.
    fn library_call(cache: &AtomicPtr<c_void>, name: &CStr) -> Option<TimespecCall> {
        let mut found = cache.load(Ordering::Acquire);
        if found.is_null() {
            // SAFETY: dlsym with a NUL-terminated name; RTLD_NEXT skips this binary's definition.
            found = unsafe { libc::dlsym(libc::RTLD_NEXT, name.as_ptr()) };
            cache.store(found, Ordering::Release);
        }
        // SAFETY: the symbol is the ALSA function of this signature (a pointer-sized timespec
        // destination, whichever width the library writes into it).
        (!found.is_null()).then(|| unsafe { std::mem::transmute::<*mut c_void, TimespecCall>(found) })
    }

    /// Calls libasound's `name` into room for either layout and hands on the caller's; a zero time
    /// (which cpal takes as "no timestamp") if the library has no such call.
    unsafe fn narrowed(cache: &AtomicPtr<c_void>, name: &CStr, status: *const c_void, timestamp: *mut Timespec32) {
        let mut raw = RawTimespec::unwritten();
        let result = match library_call(cache, name) {
            Some(call) => {
                call(status, &mut raw);
                narrow(&raw)
            }
            None => Timespec32 { tv_sec: 0, tv_nsec: 0 },
        };
        timestamp.write(result);
    }

    static HTSTAMP: AtomicPtr<c_void> = AtomicPtr::new(std::ptr::null_mut());
    static TRIGGER_HTSTAMP: AtomicPtr<c_void> = AtomicPtr::new(std::ptr::null_mut());

    /// # Safety
    /// As ALSA's: a valid status and a writable timespec.
    #[no_mangle]
    pub unsafe extern "C" fn snd_pcm_status_get_htstamp(status: *const c_void, timestamp: *mut Timespec32) {
        narrowed(&HTSTAMP, c"snd_pcm_status_get_htstamp", status, timestamp);
    }

    /// # Safety
    /// As ALSA's: a valid status and a writable timespec.
    #[no_mangle]
    pub unsafe extern "C" fn snd_pcm_status_get_trigger_htstamp(status: *const c_void, timestamp: *mut Timespec32) {
        narrowed(
            &TRIGGER_HTSTAMP,
            c"snd_pcm_status_get_trigger_htstamp",
            status,
            timestamp,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Writes `bytes` as a library would, over the unwritten buffer.
    fn written_by_library(bytes: &[u8]) -> RawTimespec {
        let mut raw = RawTimespec::unwritten();
        let mut buffer = [0u8; 16];
        for (word, chunk) in raw.0.iter().zip(buffer.chunks_mut(4)) {
            chunk.copy_from_slice(&word.to_le_bytes());
        }
        buffer[..bytes.len()].copy_from_slice(bytes);
        for (word, chunk) in raw.0.iter_mut().zip(buffer.chunks(4)) {
            *word = u32::from_le_bytes(chunk.try_into().unwrap());
        }
        raw
    }

    #[test]
    fn a_32_bit_library_timespec_passes_unchanged() {
        let mut bytes = Vec::new();
        bytes.extend_from_slice(&1_766_000_000i32.to_le_bytes());
        bytes.extend_from_slice(&999_999_999i32.to_le_bytes());
        let raw = written_by_library(&bytes);
        assert_eq!(
            narrow(&raw),
            Timespec32 {
                tv_sec: 1_766_000_000,
                tv_nsec: 999_999_999
            }
        );
    }

    #[test]
    fn a_64_bit_library_timespec_is_narrowed_whatever_its_padding() {
        for padding in [0u32, UNWRITTEN, 0xdead_beef] {
            for (seconds, nanos) in [(1_766_000_123i64, 0i32), (5, 123_456_789), (0, 999_999_999)] {
                let mut bytes = Vec::new();
                bytes.extend_from_slice(&seconds.to_le_bytes());
                bytes.extend_from_slice(&nanos.to_le_bytes());
                bytes.extend_from_slice(&padding.to_le_bytes());
                let raw = written_by_library(&bytes);
                assert_eq!(
                    narrow(&raw),
                    Timespec32 {
                        tv_sec: seconds as i32,
                        tv_nsec: nanos
                    },
                    "{seconds} s {nanos} ns, padding {padding:#x}"
                );
            }
        }
    }

    #[test]
    fn seconds_past_2038_saturate_rather_than_wrap() {
        let mut bytes = Vec::new();
        bytes.extend_from_slice(&(i64::from(i32::MAX) + 10).to_le_bytes());
        bytes.extend_from_slice(&7i32.to_le_bytes());
        assert_eq!(narrow(&written_by_library(&bytes)).tv_sec, i32::MAX);
    }

    #[test]
    fn the_buffer_has_the_64_bit_layout_s_size_and_alignment() {
        assert_eq!(std::mem::size_of::<RawTimespec>(), 16);
        assert_eq!(std::mem::align_of::<RawTimespec>(), 8);
        assert_eq!(std::mem::size_of::<Timespec32>(), 8);
    }
}

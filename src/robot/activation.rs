//! Sockets passed by the service manager (socket activation, sd_listen_fds(3)): systemd creates
//! a socket unit's sockets in the host's network namespace and hands them to the service as file
//! descriptors from 3 on, announced by `LISTEN_PID` (the process they are for), `LISTEN_FDS`
//! (how many) and `LISTEN_FDNAMES` (their `FileDescriptorName=`s, colon-separated). The unit
//! itself keeps `PrivateNetwork=yes` and `RestrictAddressFamilies=AF_UNIX`: both limit the
//! sockets a process creates, not sending on one it inherited (systemd.exec(5)).
//!
//! Input: the process environment and its open file descriptors. Output: the passed datagram
//! socket of a given name, or none when nothing was passed to this process (a run by hand).

use std::net::UdpSocket;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};

/// The first passed file descriptor (`SD_LISTEN_FDS_START`).
const FIRST_FD: RawFd = 3;
/// More descriptors than any socket unit passes: a larger `LISTEN_FDS` is refused.
pub const MAX_PASSED: usize = 1024;

/// Why the passed file descriptors cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ActivationError {
    #[error("LISTEN_FDS={0:?} is not a count of file descriptors")]
    Count(String),
    #[error("LISTEN_FDNAMES names {names} file descriptors, LISTEN_FDS={count}")]
    Names { names: usize, count: usize },
    #[error("the passed file descriptor {fd} is not open")]
    NotOpen { fd: RawFd },
    #[error("the passed file descriptor {fd} (`{name}`) is not a datagram socket")]
    NotDatagram { fd: RawFd, name: String },
}

/// What the `LISTEN_*` variables announce for the process `own_pid`: the names of the passed
/// descriptors (3, 4, ... in order; empty where unnamed), or none when nothing was passed to it
/// (no variables, or a `LISTEN_PID` of another process, e.g. an activated parent's). Pure: the
/// variables' text in, checked against the protocol.
pub fn announced_descriptors(
    pid: Option<&str>,
    count: Option<&str>,
    names: Option<&str>,
    own_pid: u32,
) -> Result<Option<Vec<String>>, ActivationError> {
    if pid.and_then(|p| p.parse::<u32>().ok()) != Some(own_pid) {
        return Ok(None);
    }
    let Some(count_text) = count else { return Ok(None) };
    let count: usize = count_text
        .parse()
        .ok()
        .filter(|&n: &usize| n <= MAX_PASSED)
        .ok_or_else(|| ActivationError::Count(count_text.to_string()))?;
    let names: Vec<String> = match names {
        Some(names) => names.split(':').map(str::to_owned).collect(),
        None => vec![String::new(); count],
    };
    if names.len() != count {
        return Err(ActivationError::Names {
            names: names.len(),
            count,
        });
    }
    Ok(Some(names))
}

/// The passed datagram socket named `name` (its socket unit's `FileDescriptorName=`), or the
/// only one passed when none is named. The `LISTEN_*` variables are removed, so nothing the
/// daemon starts takes the descriptors again; call it before any thread starts. The other
/// passed descriptors are closed (systemd keeps its own).
pub fn take_datagram_socket(name: &str) -> Result<Option<UdpSocket>, ActivationError> {
    let [pid, count, names] = ["LISTEN_PID", "LISTEN_FDS", "LISTEN_FDNAMES"].map(|var| {
        let value = std::env::var(var).ok();
        std::env::remove_var(var);
        value
    });
    let announced = announced_descriptors(pid.as_deref(), count.as_deref(), names.as_deref(), std::process::id())?;
    let Some(names) = announced else { return Ok(None) };
    let count = names.len();
    let mut passed = Vec::with_capacity(count);
    for (fd, fd_name) in (FIRST_FD..).zip(names) {
        // Set close-on-exec as sd_listen_fds does; fails on a descriptor that is not open.
        if unsafe { libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC) } == -1 {
            return Err(ActivationError::NotOpen { fd });
        }
        // The protocol gives these descriptors to this process, and nothing else owns them.
        passed.push((fd_name, unsafe { OwnedFd::from_raw_fd(fd) }));
    }
    let chosen = match passed.iter().position(|(n, _)| n == name) {
        Some(i) => passed.swap_remove(i),
        None if passed.len() == 1 && passed[0].0.is_empty() => passed.remove(0),
        None => return Ok(None),
    };
    let (fd_name, fd) = chosen;
    if socket_type(&fd) != Some(libc::SOCK_DGRAM) {
        return Err(ActivationError::NotDatagram {
            fd: fd.as_raw_fd(),
            name: fd_name,
        });
    }
    Ok(Some(UdpSocket::from(fd)))
}

/// SO_TYPE of a socket; `None` for a descriptor that is not one.
fn socket_type(fd: &OwnedFd) -> Option<libc::c_int> {
    let mut kind: libc::c_int = 0;
    let mut length = std::mem::size_of::<libc::c_int>() as libc::socklen_t;
    let status = unsafe {
        libc::getsockopt(
            fd.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_TYPE,
            (&mut kind as *mut libc::c_int).cast(),
            &mut length,
        )
    };
    (status == 0).then_some(kind)
}

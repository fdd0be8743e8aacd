//! Service notification: tells the service manager that the daemon is ready, that it is alive
//! after every cycle, what it last did, and that it is stopping. The systemd backend speaks
//! sd_notify (`READY=1`, `WATCHDOG=1`, `STATUS=`, `STOPPING=1`) and is built with the `systemd`
//! feature; [`NullNotifier`] is for a build without it.
//!
//! Notification is best effort: a daemon that cannot reach its service manager runs on, so a
//! backend logs its own failures and the daemon never sees them.

/// The daemon's view of its service manager.
pub trait ServiceNotifier: Send + Sync {
    /// Start-up is done: the loop is about to wait for its first window.
    fn ready(&self);
    /// A cycle completed: the daemon is alive.
    fn watchdog(&self);
    /// What the daemon last did, in one line (shown by `systemctl status`).
    fn status(&self, text: &str);
    /// The daemon is stopping.
    fn stopping(&self);
}

/// For a build without a service manager to tell: does nothing.
#[derive(Debug, Clone, Copy, Default)]
pub struct NullNotifier;

impl ServiceNotifier for NullNotifier {
    fn ready(&self) {}
    fn watchdog(&self) {}
    fn status(&self, _text: &str) {}
    fn stopping(&self) {}
}

/// systemd's notify socket (`NOTIFY_SOCKET`; without it every call does nothing, as when the
/// daemon runs outside systemd).
#[cfg(feature = "systemd")]
#[derive(Debug, Clone, Copy, Default)]
pub struct SystemdNotifier;

#[cfg(feature = "systemd")]
impl SystemdNotifier {
    fn send(state: sd_notify::NotifyState) {
        if let Err(e) = sd_notify::notify(&[state]) {
            log::warn!("sd_notify: {e}");
        }
    }
}

#[cfg(feature = "systemd")]
impl ServiceNotifier for SystemdNotifier {
    fn ready(&self) {
        Self::send(sd_notify::NotifyState::Ready);
    }

    fn watchdog(&self) {
        Self::send(sd_notify::NotifyState::Watchdog);
    }

    fn status(&self, text: &str) {
        // One assignment per line: a newline inside the text would end it early.
        let line = text.replace('\n', " ");
        Self::send(sd_notify::NotifyState::Status(&line));
    }

    fn stopping(&self) {
        Self::send(sd_notify::NotifyState::Stopping);
    }
}

//! The real-rig guard: the one place that decides whether a command may put frames that
//! move a rig on a CAN interface.
//!
//! Which commands are guarded, and why the others are not:
//!
//! | command | moves a rig? | guard |
//! | --- | --- | --- |
//! | `run` (`run.actuators = "can"`) | yes: Force commands to the rig | [`RigGuard::check_iface`] on `can.rig_iface`, plus `safety.arm = "operator"` |
//! | `latency` | yes: enabled Force frames (20 % of the limit at 5 Hz) | [`RigGuard::check_iface`] |
//! | `slew-verify` | yes: steps, ramps and a chirp at the test slew | [`RigGuard::check_iface`] |
//! | `watchdog-verify` | yes: holds force, then goes silent | [`RigGuard::check_iface`] |
//! | `identify` | yes: a chirp or multisine per axle through the bench | as `run`: [`RigGuard::check_iface`] on `can.rig_iface`, plus `safety.arm = "operator"` |
//! | `rig-sim` | no: it *is* the (emulated) rig; it sends feedback, never commands | none |
//! | `ecu-sim` | no: it sends controller requests, which the bench validates and clips to its envelope before anything reaches a rig | none |
//! | `jitter`, `controller`, `shm-rig`, `shm-bench`, offline commands | no CAN at all | none |
//!
//! The guard fails closed: an interface that sysfs does not positively show as virtual
//! (missing, unreadable, an odd name) counts as real. What is real is read from
//! [`sysfs_root`] (`RT_RUNNER_SYSFS_ROOT` lets a test fake a real `can7`).

use crate::process::{self, CmdError};
use crate::transport::can::socket::{classify_iface, sysfs_root, IfaceKind};

/// The operator's opt-in to drive real hardware: `--arm`, the same flag on every command
/// that can move a rig.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct ArmArgs {
    /// Arm the rig: needed to drive a real (non-virtual, or unclassifiable) CAN
    /// interface. Clear the rig first.
    #[arg(long)]
    pub arm: bool,
    /// Deprecated alias of `--arm`.
    #[arg(long, hide = true)]
    pub allow_real_rig: bool,
}

impl ArmArgs {
    /// `--arm` or its deprecated alias; the alias prints a deprecation note on stderr.
    pub fn armed(&self) -> bool {
        if self.allow_real_rig {
            process::note(
                "--allow-real-rig is deprecated: use --arm (the same flag on every command)",
            );
        }
        self.arm || self.allow_real_rig
    }
}

/// Decides, for one command, whether it may put frames that move a rig on an interface.
#[derive(Debug, Clone, Copy)]
pub struct RigGuard {
    /// The command, as the operator typed it (`latency`, `slew-verify`, …).
    command: &'static str,
    /// The operator passed `--arm`.
    armed: bool,
}

impl RigGuard {
    /// The guard of `command` with the operator's `arm` flags.
    pub fn new(command: &'static str, arm: &ArmArgs) -> Self {
        Self {
            command,
            armed: arm.armed(),
        }
    }

    /// True if the operator armed the rig.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// Refuses (exit 2) to drive `iface` unless it is virtual or the operator armed the
    /// rig; `what` says what the command would do to the rig. Call it before any socket
    /// is opened, any child started or any file written.
    pub fn check_iface(&self, iface: &str, what: &str) -> Result<(), CmdError> {
        if self.armed {
            return Ok(());
        }
        let why = match classify_iface(&sysfs_root(), iface) {
            IfaceKind::Virtual => return Ok(()),
            IfaceKind::Real => "is a real CAN interface (not virtual)".to_string(),
            IfaceKind::Unknown(reason) => {
                format!("cannot be classified ({reason}), so it counts as a real CAN interface")
            }
        };
        Err(CmdError::refused(format!(
            "`{iface}` {why}: rt-runner {} {what}; clear the rig and pass --arm to arm it",
            self.command
        )))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn armed_passes_and_the_alias_arms() {
        let arm = ArmArgs {
            arm: true,
            allow_real_rig: false,
        };
        assert!(RigGuard::new("latency", &arm)
            .check_iface("..", "x")
            .is_ok());
        let alias = ArmArgs {
            arm: false,
            allow_real_rig: true,
        };
        assert!(RigGuard::new("latency", &alias).armed());
    }

    #[test]
    fn an_unclassifiable_name_is_refused_naming_command_and_flag() {
        let g = RigGuard::new("latency", &ArmArgs::default());
        let e = g.check_iface("../x", "sends Force frames").unwrap_err();
        assert_eq!(e.exit, process::Exit::Refused);
        assert!(
            e.msg.contains("`../x`")
                && e.msg.contains("rt-runner latency")
                && e.msg.contains("--arm"),
            "{e}"
        );
    }
}

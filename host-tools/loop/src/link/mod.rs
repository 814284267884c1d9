//! The host end of the firmware link: spawn `firmware-sim FLASH_IMAGE`, send
//! frames on its stdin, read its answers from its stdout with a deadline on
//! every read.
//!
//! [`Target::QemuM7`] runs the same firmware logic as the bare-metal
//! Cortex-M7 binary (`firmware-m7/`) under `qemu-system-arm -machine
//! mps2-an500 -icount shift=0` instead ([`qemu_command`]): the link bytes
//! cross QEMU's stdin/stdout by semihosting, the flash image is loaded at
//! [`M7_MODEL_ADDR`], and `tick_cost` is guest instructions (deterministic).
//!
//! The frame format is the firmware's own (`a3rnn_firmware_sim::link`, the
//! one home); this module only moves bytes. Like the plant bridge
//! (`crate::plant::bridge`), a reader thread turns the child's stdout into
//! decoded messages on a channel (so reads time out with `recv_timeout`), and
//! another keeps the tail of its stderr, which every error carries with the
//! exit status.
use crate::child::{Death, Received, Supervised};
use a3rnn_firmware_sim::link::{
    self, Command, Dir, Event, FrameReader, FwMsg, HelloReport, HostMsg, Status, FW_FRAME_MAX,
    HOST_FRAME_MAX, HOST_PAYLOAD_MAX, IMAGE_BYTES, JOINTS,
};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::time::Duration;
use thiserror::Error;

/// How much of the firmware's stderr an error carries.
/// Name of the firmware binary.
pub const BINARY: &str = "firmware-sim";
/// Environment variable naming the firmware binary explicitly.
pub const BINARY_ENV: &str = "A3_FIRMWARE_SIM";
/// Name of the Cortex-M7 firmware ELF (`firmware-m7/`, built by `scripts/build-m7.sh`).
pub const M7_BINARY: &str = "firmware-m7";
/// Environment variable naming the Cortex-M7 firmware ELF explicitly.
pub const M7_BINARY_ENV: &str = "A3_FIRMWARE_M7";
/// Environment variable naming the QEMU binary (default `qemu-system-arm` on `PATH`).
pub const QEMU_ENV: &str = "A3_QEMU";
/// Where QEMU loads the flash image: the M7 firmware's model partition (`firmware-m7/memory.x`).
pub const M7_MODEL_ADDR: u32 = 0x0020_0000;
/// Default deadline for each answer.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(30);

/// What can go wrong talking to the firmware.
#[derive(Debug, Error)]
pub enum LinkError {
    /// No firmware binary was found.
    #[error("cannot find the {BINARY} binary (looked at: {looked}); build it with `cargo build -p a3rnn-firmware-sim --bin {BINARY}` or set ${BINARY_ENV}")]
    NotFound {
        /// Where we looked.
        looked: String,
    },
    /// No Cortex-M7 firmware ELF was found (`--target qemu-m7`).
    #[error("cannot find the Cortex-M7 firmware ELF {M7_BINARY} (looked at: {looked}); build it with `bash scripts/build-m7.sh` or set ${M7_BINARY_ENV}")]
    M7NotFound {
        /// Where we looked.
        looked: String,
    },
    /// The process could not be started.
    #[error("could not start the firmware ({program}): {source}")]
    Spawn {
        /// Program that was run.
        program: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// No answer within the deadline; the process was killed.
    #[error("the firmware did not answer {what} within {secs:.1} s (killed it). Its stderr ends with:\n{stderr}")]
    Timeout {
        /// What we were waiting for.
        what: String,
        /// The deadline.
        secs: f64,
        /// Tail of its stderr.
        stderr: String,
    },
    /// The process ended (or closed stdout) while we needed it.
    #[error("the firmware died while {what} ({status}). Its stderr ends with:\n{stderr}")]
    Died {
        /// What we were doing.
        what: String,
        /// Exit status as text.
        status: String,
        /// Tail of its stderr.
        stderr: String,
    },
    /// The firmware sent a frame the host could not read.
    #[error("the firmware sent an unreadable frame ({0})")]
    Corrupt(link::Reject),
    /// The firmware answered with something else than expected.
    #[error("the firmware answered {what} with {got}")]
    Unexpected {
        /// The request.
        what: String,
        /// What came back.
        got: String,
    },
    /// The caller broke the protocol (bad image size, tick not newer).
    #[error("{0}")]
    Usage(String),
}

/// Where to find `firmware-sim`: `$A3_FIRMWARE_SIM`, else beside the current
/// executable, else one folder up (test binaries live in `target/*/deps/`).
pub fn locate_binary() -> Result<PathBuf, LinkError> {
    let mut looked = Vec::new();
    if let Some(p) = std::env::var_os(BINARY_ENV) {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(p);
        }
        looked.push(format!("${BINARY_ENV}={}", p.display()));
    }
    if let Ok(exe) = std::env::current_exe() {
        let name = format!("{BINARY}{}", std::env::consts::EXE_SUFFIX);
        let mut dir = exe.parent();
        for _ in 0..2 {
            let Some(d) = dir else { break };
            let p = d.join(&name);
            if p.is_file() {
                return Ok(p);
            }
            looked.push(p.display().to_string());
            dir = d.parent();
        }
    }
    Err(LinkError::NotFound {
        looked: looked.join(", "),
    })
}

/// Where to find the Cortex-M7 firmware ELF: `$A3_FIRMWARE_M7`, else
/// `thumbv7em-none-eabihf/release/firmware-m7` in the target folder of the
/// current executable (one or two folders up: `target/debug/a3`,
/// `target/debug/deps/test-…`), where `scripts/build-m7.sh` puts it.
pub fn locate_m7_binary() -> Result<PathBuf, LinkError> {
    let mut looked = Vec::new();
    if let Some(p) = std::env::var_os(M7_BINARY_ENV) {
        let p = PathBuf::from(p);
        if p.is_file() {
            return Ok(p);
        }
        looked.push(format!("${M7_BINARY_ENV}={}", p.display()));
    }
    if let Ok(exe) = std::env::current_exe() {
        for dir in exe.ancestors().skip(2).take(2) {
            let p = dir
                .join("thumbv7em-none-eabihf")
                .join("release")
                .join(M7_BINARY);
            if p.is_file() {
                return Ok(p);
            }
            looked.push(p.display().to_string());
        }
    }
    Err(LinkError::M7NotFound {
        looked: looked.join(", "),
    })
}

/// The QEMU command that runs the Cortex-M7 firmware `elf` on the flash
/// image file `image` with firmware arguments `args` (its semihosting command
/// line: `--hold`, `--layers`, `--bench N`). Its stdin/stdout are the link,
/// its stderr QEMU's and the firmware's messages. Binary bytes pass unchanged:
/// no serial port or monitor shares the terminal.
pub fn qemu_command(elf: &Path, image: &Path, args: &[String]) -> std::process::Command {
    let qemu = std::env::var_os(QEMU_ENV).unwrap_or_else(|| "qemu-system-arm".into());
    let mut semi = format!("enable=on,target=native,arg={M7_BINARY}");
    for a in args {
        // QEMU's option syntax: a comma inside a value is written twice.
        semi.push_str(&format!(",arg={}", a.replace(',', ",,")));
    }
    let mut cmd = std::process::Command::new(qemu);
    cmd.args(["-machine", "mps2-an500", "-cpu", "cortex-m7"])
        .args(["-nographic", "-serial", "none", "-monitor", "none"])
        // One instruction = one virtual ns: SysTick counts guest instructions.
        .args(["-icount", "shift=0"])
        .args(["-semihosting-config", &semi])
        .arg("-kernel")
        .arg(elf)
        .arg("-device")
        .arg(format!(
            "loader,file={},addr={M7_MODEL_ADDR:#x}",
            image.display().to_string().replace(',', ",,")
        ));
    cmd
}

/// Which firmware the link drives.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Target {
    /// The `firmware-sim` host process; `tick_cost` = wall-clock ns.
    #[default]
    Host,
    /// The Cortex-M7 firmware under QEMU ([`qemu_command`]); `tick_cost` =
    /// guest instructions, the same every run.
    QemuM7,
}

impl Target {
    /// The name on the command line: `host` or `qemu-m7`.
    pub fn name(self) -> &'static str {
        match self {
            Target::Host => "host",
            Target::QemuM7 => "qemu-m7",
        }
    }
}

impl std::str::FromStr for Target {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "host" => Ok(Target::Host),
            "qemu-m7" => Ok(Target::QemuM7),
            _ => Err(format!("unknown target {s:?}: host or qemu-m7")),
        }
    }
}

/// How to start the firmware.
#[derive(Clone, Debug)]
pub struct LinkOptions {
    /// The binary: `firmware-sim` (`None` = [`locate_binary`]) or, for
    /// [`Target::QemuM7`], the firmware ELF (`None` = [`locate_m7_binary`]).
    pub program: Option<PathBuf>,
    /// Deadline for each answer.
    pub timeout: Duration,
    /// Extra firmware arguments (e.g. `--hold`; under QEMU also `--layers`).
    pub args: Vec<String>,
    /// Which firmware: the host process (default) or the M7 under QEMU.
    pub target: Target,
}

impl Default for LinkOptions {
    fn default() -> Self {
        LinkOptions {
            program: None,
            timeout: DEFAULT_TIMEOUT,
            args: Vec::new(),
            target: Target::Host,
        }
    }
}

type Incoming = Result<(u32, FwMsg), link::Reject>;

/// A live `firmware-sim` process.
pub struct FirmwareLink {
    proc: Supervised<Incoming>,
    timeout: Duration,
    scratch: Vec<u8>,
    out: Vec<u8>,
    last_tick: Option<u32>,
}

impl FirmwareLink {
    /// Start the firmware on `image` (a flash image file). Does not talk to
    /// it yet: call [`FirmwareLink::hello`].
    pub fn spawn(image: &Path, opts: &LinkOptions) -> Result<FirmwareLink, LinkError> {
        let (cmd, program) = match opts.target {
            Target::Host => {
                let program = match &opts.program {
                    Some(p) => p.clone(),
                    None => locate_binary()?,
                };
                let mut cmd = std::process::Command::new(&program);
                cmd.args(&opts.args).arg(image);
                (cmd, program)
            }
            Target::QemuM7 => {
                let elf = match &opts.program {
                    Some(p) => p.clone(),
                    None => locate_m7_binary()?,
                };
                let cmd = qemu_command(&elf, image, &opts.args);
                let program = PathBuf::from(cmd.get_program());
                (cmd, program)
            }
        };
        let proc = Supervised::spawn(cmd, 64, |mut stdout, tx| {
            let mut reader = Box::new(FrameReader::<FW_FRAME_MAX>::new(Dir::FwToHost));
            let mut buf = vec![0u8; 16 * 1024];
            loop {
                let n = match stdout.read(&mut buf) {
                    Ok(0) => {
                        let _ = tx.send(Err(std::io::ErrorKind::UnexpectedEof.into()));
                        return;
                    }
                    Ok(n) => n,
                    Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        return;
                    }
                };
                let mut rest = &buf[..n];
                while !rest.is_empty() {
                    let (ev, r) = reader.next(rest);
                    rest = r;
                    let msg = match ev {
                        None => continue,
                        Some(Event::Rejected(j)) => Err(j),
                        Some(Event::Frame(f)) => link::decode_fw(f.payload).map(|m| (f.tick, m)),
                    };
                    if tx.send(Ok(msg)).is_err() {
                        return;
                    }
                }
            }
        })
        .map_err(|source| LinkError::Spawn {
            program: program.display().to_string(),
            source,
        })?;
        Ok(FirmwareLink {
            proc,
            timeout: opts.timeout,
            scratch: vec![0; HOST_PAYLOAD_MAX],
            out: vec![0; HOST_FRAME_MAX],
            last_tick: None,
        })
    }

    /// Ask for the hello: the boot report or the safe-mode reason.
    pub fn hello(&mut self) -> Result<HelloReport, LinkError> {
        self.send(0, &HostMsg::Hello, "hello")?;
        self.expect_hello("hello")
    }

    /// Start a new episode; the firmware answers with its hello.
    pub fn reset(&mut self) -> Result<HelloReport, LinkError> {
        self.send(0, &HostMsg::Reset, "reset")?;
        self.last_tick = None;
        self.expect_hello("reset")
    }

    /// One tick: send the observation, return the firmware's command for it.
    /// `tick` must be newer than the last one since reset (the firmware drops
    /// the others), `image` [`IMAGE_BYTES`] long, joints 7 × µrad + gripper Q15.
    pub fn observe(
        &mut self,
        tick: u32,
        image: &[u8],
        joints: &[i32; JOINTS],
    ) -> Result<Command, LinkError> {
        if image.len() != IMAGE_BYTES {
            return Err(LinkError::Usage(format!(
                "an observation image is {IMAGE_BYTES} bytes (64×64 RGB), this one {}",
                image.len()
            )));
        }
        if let Some(last) = self.last_tick {
            if tick <= last {
                return Err(LinkError::Usage(format!(
                    "observation tick {tick} is not newer than the last one ({last}); the firmware would drop it"
                )));
            }
        }
        let msg = HostMsg::Observation {
            image,
            joints: *joints,
        };
        let what = format!("observation {tick}");
        self.send(tick, &msg, &what)?;
        self.last_tick = Some(tick);
        loop {
            match self.recv(&what)? {
                (_, FwMsg::Command(c))
                    if c.tick == tick && !c.status.contains(Status::POLL_REPLY) =>
                {
                    return Ok(c)
                }
                // A late answer to an earlier poll: not this tick's.
                (_, FwMsg::Command(c)) if c.status.contains(Status::POLL_REPLY) => continue,
                (_, other) => {
                    return Err(LinkError::Unexpected {
                        what,
                        got: describe(&other),
                    })
                }
            }
        }
    }

    /// "Nothing came in time": the firmware answers with its current command
    /// (`POLL_REPLY`, `WATCHDOG_HOLD` once it holds) or, before any, its hello.
    pub fn poll(&mut self) -> Result<FwMsg, LinkError> {
        self.send(0, &HostMsg::Poll, "poll")?;
        Ok(self.recv("poll")?.1)
    }

    /// Write raw bytes to the link (fault injection: corrupted, truncated or
    /// garbage frames). Answers, if any, are read with [`FirmwareLink::try_recv`].
    pub fn send_raw(&mut self, bytes: &[u8], what: &str) -> Result<(), LinkError> {
        self.proc
            .write(bytes)
            .map_err(|d| died(&format!("sending {what}"), d))
    }

    /// One frame's bytes for `msg` at `tick` (what [`FirmwareLink::observe`] sends).
    pub fn encode(&mut self, tick: u32, msg: &HostMsg<'_>) -> Vec<u8> {
        link::encode(Dir::HostToFw, tick, msg, &mut self.scratch, &mut self.out)
            .expect("host messages fit the compiled frame size")
            .to_vec()
    }

    /// Wait up to `wait` for an answer; `None` if none came (the process is
    /// left running, unlike a missed deadline in the typed calls).
    pub fn try_recv(&mut self, wait: Duration) -> Result<Option<(u32, FwMsg)>, LinkError> {
        match self.proc.try_recv(wait) {
            Received::Msg(Ok(m)) => Ok(Some(m)),
            Received::Msg(Err(j)) => Err(LinkError::Corrupt(j)),
            Received::Died(d) => Err(died("waiting for an answer", d)),
            Received::Timeout => Ok(None),
        }
    }

    /// Close stdin and wait for the firmware to exit; its exit status.
    pub fn close(self) -> Result<std::process::ExitStatus, LinkError> {
        self.close_with_stderr().map(|(st, _)| st)
    }

    /// [`FirmwareLink::close`], with the tail of what the firmware wrote on stderr (the
    /// M7 build reports its stack high water there at end of input).
    pub fn close_with_stderr(mut self) -> Result<(std::process::ExitStatus, String), LinkError> {
        let st = self.proc.close().map_err(|e| LinkError::Died {
            what: "closing".into(),
            status: e.to_string(),
            stderr: self.proc.stderr_tail(),
        })?;
        // The stderr reader thread may still be draining the pipe after the exit:
        // wait until the tail stops changing (at most ~1 s).
        let mut tail = self.proc.stderr_tail();
        for _ in 0..20 {
            std::thread::sleep(Duration::from_millis(50));
            let now = self.proc.stderr_tail();
            if now == tail {
                break;
            }
            tail = now;
        }
        Ok((st, tail))
    }

    fn send(&mut self, tick: u32, msg: &HostMsg<'_>, what: &str) -> Result<(), LinkError> {
        let frame = link::encode(Dir::HostToFw, tick, msg, &mut self.scratch, &mut self.out)
            .map_err(|e| LinkError::Usage(e.to_string()))?
            .to_vec();
        self.send_raw(&frame, what)
    }

    fn expect_hello(&mut self, what: &str) -> Result<HelloReport, LinkError> {
        loop {
            match self.recv(what)? {
                (_, FwMsg::HelloReport(h)) => return Ok(h),
                (_, FwMsg::Command(c)) if c.status.contains(Status::POLL_REPLY) => continue,
                (_, other) => {
                    return Err(LinkError::Unexpected {
                        what: what.to_string(),
                        got: describe(&other),
                    })
                }
            }
        }
    }

    fn recv(&mut self, what: &str) -> Result<(u32, FwMsg), LinkError> {
        match self.proc.recv(self.timeout) {
            Received::Msg(Ok(m)) => Ok(m),
            Received::Msg(Err(j)) => Err(LinkError::Corrupt(j)),
            Received::Died(d) => Err(died(&format!("waiting for the answer to {what}"), d)),
            Received::Timeout => Err(LinkError::Timeout {
                what: what.to_string(),
                secs: self.timeout.as_secs_f64(),
                stderr: self.proc.stderr_tail(),
            }),
        }
    }
}

fn died(what: &str, d: Death) -> LinkError {
    LinkError::Died {
        what: what.to_string(),
        status: d.status,
        stderr: d.stderr,
    }
}

fn describe(m: &FwMsg) -> String {
    match m {
        FwMsg::HelloReport(_) => "a hello report".to_string(),
        FwMsg::Command(c) => format!("a command for tick {} ({:?})", c.tick, c.status),
    }
}

/// One line describing a hello: `ready: blob N bytes, crc X, T tensors, variant V`
/// or `safe mode: REASON`.
pub fn boot_line(h: &HelloReport) -> String {
    match &h.boot {
        link::BootStatus::Ready {
            blob_len,
            blob_crc,
            tensors,
            config,
        } => {
            let variant = a3rnn_runtime::config::Variant::from_u8(config.variant)
                .map_or("unknown", |v| v.name());
            format!("ready: blob {blob_len} bytes, crc {blob_crc:08x}, {tensors} tensors, variant {variant}")
        }
        link::BootStatus::Safe { reason } => format!("safe mode: {reason}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_m7_elf_is_named_as_such_not_as_the_host_firmware() {
        let m7 = LinkError::M7NotFound { looked: "x".into() }.to_string();
        assert!(
            m7.contains("Cortex-M7") && m7.contains("build-m7.sh"),
            "{m7}"
        );
        assert!(!m7.contains("firmware-sim"), "{m7}");
        let host = LinkError::NotFound { looked: "x".into() }.to_string();
        assert!(host.contains("firmware-sim"), "{host}");
    }
}

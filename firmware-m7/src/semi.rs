//! Semihosting calls (Arm's `BKPT 0xAB` interface), the firmware's only I/O:
//! QEMU with `-semihosting-config enable=on,target=native` serves them on its
//! own stdin/stdout/stderr, fast and deterministic (the UART model is ~1000×
//! slower). The one module with `unsafe` for I/O.
use core::arch::asm;

const SYS_OPEN: usize = 0x01;
const SYS_WRITE: usize = 0x05;
const SYS_READ: usize = 0x06;
const SYS_GET_CMDLINE: usize = 0x15;
const SYS_EXIT_EXTENDED: usize = 0x20;
/// `ADP_Stopped_ApplicationExit`: the reason code of a normal exit.
const APPLICATION_EXIT: usize = 0x20026;

fn call(op: usize, args: &[usize]) -> isize {
    let r: isize;
    // SAFETY: `BKPT 0xAB` with r0 = operation and r1 = a pointer to its
    // argument block is the semihosting calling convention; the host reads
    // `args` (alive for the call) and writes only memory the caller passed in
    // it (a buffer the caller borrows mutably for the call, see `read` and
    // `cmdline`), and returns in r0.
    unsafe {
        asm!("bkpt #0xab", inout("r0") op => r, in("r1") args.as_ptr(), options(nostack));
    }
    r
}

/// A semihosting file handle.
#[derive(Clone, Copy)]
pub struct Handle(usize);

/// Open a host file (`:tt` = the console); `mode` is an `fopen` mode index
/// (0 `r`, 1 `rb`, 4 `w`, 5 `wb`, 8 `a`).
pub fn open(name: &[u8], mode: usize) -> Option<Handle> {
    // The host reads a NUL-terminated name; `name.len()` excludes the NUL.
    debug_assert!(name.last() == Some(&0));
    let h = call(SYS_OPEN, &[name.as_ptr() as usize, mode, name.len() - 1]);
    (h >= 0).then_some(Handle(h as usize))
}

/// Read up to `buf.len()` bytes; how many came (0 = end of file or error).
pub fn read(h: Handle, buf: &mut [u8]) -> usize {
    // The host's answer is how many bytes it did *not* read.
    let left = call(SYS_READ, &[h.0, buf.as_mut_ptr() as usize, buf.len()]);
    if left < 0 {
        return 0;
    }
    buf.len().saturating_sub(left as usize)
}

/// Write all of `bytes`; false if the host could not.
pub fn write(h: Handle, bytes: &[u8]) -> bool {
    call(SYS_WRITE, &[h.0, bytes.as_ptr() as usize, bytes.len()]) == 0
}

/// The command line QEMU passes (`-semihosting-config arg=…`), into `buf`;
/// the bytes written (no NUL).
pub fn cmdline(buf: &mut [u8]) -> &[u8] {
    let mut block = [buf.as_mut_ptr() as usize, buf.len()];
    let r: isize;
    // SAFETY: as in `call`; the host writes at most `block[1]` bytes into
    // `buf` (borrowed mutably here) and the length it wrote into `block[1]`.
    unsafe {
        asm!("bkpt #0xab", inout("r0") SYS_GET_CMDLINE => r, in("r1") block.as_mut_ptr(), options(nostack));
    }
    if r != 0 {
        return &[];
    }
    let n = block[1].min(buf.len());
    &buf[..n]
}

/// End the program (QEMU exits with `code`).
pub fn exit(code: u32) -> ! {
    loop {
        call(SYS_EXIT_EXTENDED, &[APPLICATION_EXIT, code as usize]);
    }
}

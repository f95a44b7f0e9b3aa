//! `train::allocator::keep_freed_pages` does what it says, checked by its
//! effect on the process's resident memory (`/proc/self/status`): with
//! purging immediate, a freed 64 MB block leaves; after `keep_freed_pages`
//! it stays. If the option index in `src/train/allocator.rs` named some
//! other option, one half would fail.
#![cfg(feature = "mimalloc")]

use scantag::train::allocator::{keep_freed_pages, purge_delay_ms, set_purge_delay_ms};

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

const BLOCK: usize = 64 << 20;

fn resident_bytes() -> i64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let kib = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<i64>().ok());
    assert!(kib.is_some(), "no VmRSS in /proc/self/status");
    kib.unwrap_or(0) * 1024
}

/// Resident memory after a touched 64 MB block was freed, minus with the
/// block live.
fn resident_change_on_free() -> i64 {
    let mut block = vec![0u8; BLOCK];
    for i in (0..BLOCK).step_by(4096) {
        block[i] = 1;
    }
    std::hint::black_box(&block);
    let live = resident_bytes();
    drop(block);
    // A little more allocation and freeing, so mimalloc runs its purge
    // bookkeeping even if it only does so on the next call.
    for _ in 0..64 {
        std::hint::black_box(vec![1u8; 1 << 16]);
    }
    resident_bytes() - live
}

#[test]
fn keeping_freed_pages_keeps_a_freed_block_resident() {
    assert_ne!(purge_delay_ms(), -1, "purging is on by default");
    set_purge_delay_ms(0);
    assert_eq!(purge_delay_ms(), 0);
    let purged = resident_change_on_free();
    assert!(
        purged < -(BLOCK as i64 / 2),
        "with immediate purging the freed block leaves (change {purged} B)"
    );

    keep_freed_pages();
    assert_eq!(purge_delay_ms(), -1);
    let kept = resident_change_on_free();
    assert!(
        kept > -(BLOCK as i64 / 8),
        "with purging off the freed block stays resident (change {kept} B)"
    );
}

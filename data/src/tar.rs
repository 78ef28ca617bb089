//! Reading tar archives (POSIX ustar and GNU long names): the HOT3D-Clips shards are tars of
//! small per-frame files.
//!
//! Our own rather than the `tar` crate's: a shard is read from memory (already bounded by
//! `read_file`) and only its regular files' names and bytes are wanted — no file system, no
//! metadata, no links — in 40 lines whose errors name the entry's byte offset (a truncated
//! shard says where it ends), which the crate's I/O errors do not.

use crate::DataError;

/// The regular files of a tar archive, name and contents, in archive order.
pub fn read_tar(bytes: &[u8], file: &str) -> Result<Vec<(String, Vec<u8>)>, DataError> {
    let bad = |why: String| DataError::Format {
        file: file.to_string(),
        why,
    };
    let mut out = Vec::new();
    let mut at = 0;
    let mut long_name: Option<String> = None;
    while at + 512 <= bytes.len() {
        let h = &bytes[at..at + 512];
        if h.iter().all(|&b| b == 0) {
            return Ok(out);
        }
        let field = |r: std::ops::Range<usize>| {
            let f = &h[r];
            let end = f.iter().position(|&b| b == 0).unwrap_or(f.len());
            String::from_utf8_lossy(&f[..end]).into_owned()
        };
        let size_text = field(124..136);
        let size = u64::from_str_radix(size_text.trim(), 8)
            .map_err(|_| bad(format!("entry at byte {at}: bad size field '{size_text}'")))?
            as usize;
        let data_at = at + 512;
        let data = bytes
            .get(data_at..data_at + size)
            .ok_or_else(|| bad(format!("truncated: entry at byte {at} needs {size} bytes")))?;
        let name = match (long_name.take(), &h[257..262] == b"ustar") {
            (Some(n), _) => n,
            (None, true) if h[345] != 0 => format!("{}/{}", field(345..500), field(0..100)),
            _ => field(0..100),
        };
        match h[156] {
            b'0' | 0 => out.push((name, data.to_vec())),
            b'L' => {
                let end = data.iter().position(|&b| b == 0).unwrap_or(data.len());
                long_name = Some(String::from_utf8_lossy(&data[..end]).into_owned());
            }
            _ => {}
        }
        at = data_at + size.div_ceil(512) * 512;
    }
    Err(bad("truncated: no end-of-archive marker".into()))
}

//! `.npz` (NumPy zip of `.npy` arrays) reading and writing through `ndarray-npy`, and
//! [`NpzStream`], the same archive written block by block while its rows are produced.

use std::fs::File;
use std::path::Path;
use std::sync::Mutex;

use ndarray::ArrayView1;
use ndarray_npy::npy::header::{Header, Layout};
use ndarray_npy::{NpzReader, NpzWriter, ReadNpzError, WritableElement};

use crate::{Format, Log, LogError, Staged, cell_not_allowed, cell_ok, is_required};

fn format_err(path: &str, reason: String) -> LogError {
    LogError::Format {
        path: path.to_string(),
        reason,
    }
}

/// Read one 1-D array as f64, accepting float64, float32, int64 and int32 arrays.
fn column(zip: &mut NpzReader<File>, name: &str, path: &str) -> Result<Vec<f64>, LogError> {
    match zip.by_name::<ndarray::OwnedRepr<f64>, ndarray::Ix1>(name) {
        Ok(a) => return Ok(a.into_raw_vec_and_offset().0),
        Err(ReadNpzError::Npy(_)) => {}
        Err(e) => return Err(describe(e, name, path)),
    }
    if let Ok(a) = zip.by_name::<ndarray::OwnedRepr<f32>, ndarray::Ix1>(name) {
        return Ok(a.iter().map(|&v| f64::from(v)).collect());
    }
    if let Ok(a) = zip.by_name::<ndarray::OwnedRepr<i64>, ndarray::Ix1>(name) {
        return Ok(a.iter().map(|&v| v as f64).collect());
    }
    if let Ok(a) = zip.by_name::<ndarray::OwnedRepr<i32>, ndarray::Ix1>(name) {
        return Ok(a.iter().map(|&v| f64::from(v)).collect());
    }
    match zip.by_name::<ndarray::OwnedRepr<f64>, ndarray::Ix1>(name) {
        Ok(a) => Ok(a.into_raw_vec_and_offset().0),
        Err(e) => Err(describe(e, name, path)),
    }
}

fn describe(e: ReadNpzError, name: &str, path: &str) -> LogError {
    let hint = match &e {
        ReadNpzError::Zip(_) => {
            " (compressed archives from numpy.savez_compressed are not supported: use numpy.savez)"
        }
        _ => " (each column must be a 1-D float64, float32, int64 or int32 array)",
    };
    format_err(path, format!("column `{name}`: {e}{hint}"))
}

pub(crate) fn read(path: &Path, shown: &str) -> Result<Log, LogError> {
    let file = File::open(path).map_err(|source| LogError::Io {
        path: shown.to_string(),
        source,
    })?;
    let mut zip =
        NpzReader::new(file).map_err(|e| format_err(shown, format!("not an npz archive: {e}")))?;
    let names = zip
        .names()
        .map_err(|e| format_err(shown, format!("cannot list the archive: {e}")))?;
    if names.is_empty() {
        return Err(format_err(shown, "empty archive (no columns)".into()));
    }
    let mut log = Log::new();
    for name in names {
        let values = column(&mut zip, &name, shown)?;
        log.push_column(&name, values)
            .map_err(|e| format_err(shown, e.to_string()))?;
    }
    if log.is_empty() {
        return Err(format_err(shown, "no data rows".into()));
    }
    log.check_cells(shown)?;
    Ok(log)
}

pub(crate) fn write(file: File, log: &Log, shown: &str) -> Result<File, LogError> {
    let err = |e: ndarray_npy::WriteNpzError| LogError::Io {
        path: shown.to_string(),
        source: std::io::Error::other(e.to_string()),
    };
    let mut zip = NpzWriter::new(std::io::BufWriter::with_capacity(1 << 20, file));
    for (name, col) in log.names().iter().zip(log.columns()) {
        zip.add_array(name.as_str(), &ArrayView1::from(col.as_slice()))
            .map_err(err)?;
    }
    let buffered = zip.finish().map_err(err)?;
    buffered.into_inner().map_err(|e| LogError::Io {
        path: shown.to_string(),
        source: e.into_error(),
    })
}

/// Zip's fixed-size record lengths, bytes: local file header, central directory header, end of
/// central directory.
const LOCAL_HEADER: u64 = 30;
const CENTRAL_HEADER: u64 = 46;
const END_RECORD: u64 = 22;

/// Where one column lives in the archive.
struct Entry {
    /// `NAME.npy`, the archive member's name.
    member: String,
    /// The `.npy` header of a float64 array of the log's length.
    npy_header: Vec<u8>,
    /// Offset of the member's local header.
    offset: u64,
    /// Offset of the column's first value.
    data: u64,
}

/// The CRC-32 of the rows `row0..row0 + rows` of every column, as written.
struct Segment {
    row0: usize,
    rows: usize,
    crcs: Vec<crc32fast::Hasher>,
}

/// An `.npz` log of a known size written while its rows are produced, in any order and from any
/// thread: the archive's layout (uncompressed float64 `.npy` members, byte for byte what
/// [`crate::write`] writes for the same log) is fixed by the column names and the row count, so
/// every block of rows goes to its place in the file at once and the disk writes overlap the
/// work that produces the next rows. [`NpzStream::finish`] adds the members' headers and the
/// archive's directory, and moves the file into place atomically as [`crate::write`] does;
/// dropping the stream unfinished leaves no file behind.
pub struct NpzStream {
    file: File,
    staged: Staged,
    names: Vec<String>,
    required: Vec<bool>,
    rows: usize,
    entries: Vec<Entry>,
    /// Offset of the central directory.
    directory: u64,
    written: Mutex<Vec<Segment>>,
}

impl std::fmt::Debug for NpzStream {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NpzStream")
            .field("path", &self.staged.shown())
            .field("names", &self.names)
            .field("rows", &self.rows)
            .finish_non_exhaustive()
    }
}

/// The `.npy` header of a 1-D float64 array of `rows` values.
fn npy_header(rows: usize) -> Result<Vec<u8>, String> {
    Header {
        type_descriptor: <f64 as WritableElement>::type_descriptor(),
        layout: Layout::Standard,
        shape: vec![rows],
    }
    .to_bytes()
    .map_err(|e| e.to_string())
}

/// Member layout of an archive of `names` columns of `rows` float64 values, and the offset of
/// its central directory; None when it needs zip64 (a member or the archive past 4 GiB, more
/// than 65,535 members), which [`NpzStream`] does not write.
fn layout(names: &[String], rows: usize) -> Option<(Vec<Entry>, u64)> {
    if names.len() > usize::from(u16::MAX) {
        return None;
    }
    let header = npy_header(rows).ok()?;
    let size = (header.len() as u64).checked_add((rows as u64).checked_mul(8)?)?;
    let mut entries = Vec::with_capacity(names.len());
    let mut offset = 0u64;
    let mut directory_size = 0u64;
    for name in names {
        let member = format!("{name}.npy");
        let name_len = member.len() as u64;
        if size >= u64::from(u32::MAX) || name_len > u64::from(u16::MAX) {
            return None;
        }
        let data = offset + LOCAL_HEADER + name_len + header.len() as u64;
        entries.push(Entry {
            member,
            npy_header: header.clone(),
            offset,
            data,
        });
        offset = data.checked_add(8 * rows as u64)?;
        directory_size += CENTRAL_HEADER + name_len;
    }
    if offset + directory_size + END_RECORD >= u64::from(u32::MAX) {
        return None;
    }
    Some((entries, offset))
}

/// Zip's date of its members: 1980-01-01 00:00 (the zip crate's default, as [`write`] writes).
const DOS_TIME: u16 = 0;
const DOS_DATE: u16 = (1 << 5) | 1;
/// Version needed to extract a stored member (1.0), and version made by (Unix, 1.0).
const VERSION_NEEDED: u16 = 10;
const VERSION_MADE_BY: u16 = (3 << 8) | 10;
/// External attributes: a regular file, rw-r--r--.
const EXTERNAL_ATTRIBUTES: u32 = 0o100644 << 16;

fn put16(out: &mut Vec<u8>, v: u16) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// The fields a member's local header and its central directory record share, from "version
/// needed" to the extra field's length: stored (no compression), no flags, the fixed time
/// stamp, the CRC-32, `size` bytes both compressed and not, a name of `name_len` bytes.
fn put_member_fields(out: &mut Vec<u8>, crc: u32, size: u32, name_len: u16) {
    put16(out, VERSION_NEEDED);
    put16(out, 0); // flags
    put16(out, 0); // stored
    put16(out, DOS_TIME);
    put16(out, DOS_DATE);
    put32(out, crc);
    put32(out, size);
    put32(out, size);
    put16(out, name_len);
    put16(out, 0); // extra field
}

impl NpzStream {
    /// True when a log of `names.len()` columns of `rows` rows fits the archive
    /// [`NpzStream`] writes (no zip64: every member and the archive under 4 GiB);
    /// [`crate::write`] writes any size.
    pub fn fits(names: &[&str], rows: usize) -> bool {
        let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        layout(&names, rows).is_some()
    }

    /// Start the log at `path` (an `.npz`) with the columns `names` (unique, non-empty) of
    /// exactly `rows` rows: its temporary file is created now, so a destination that exists
    /// (without `overwrite`) or a folder that cannot be written is an error before any row is
    /// produced.
    pub fn create(
        path: impl AsRef<Path>,
        names: &[&str],
        rows: usize,
        overwrite: bool,
    ) -> Result<Self, LogError> {
        let path = path.as_ref();
        let shown = path.display().to_string();
        if Format::of(path)? != Format::Npz {
            return Err(format_err(
                &shown,
                "a streamed log is an .npz archive".into(),
            ));
        }
        // The same names a log in memory accepts.
        Log::with_columns(names, 0)?;
        if names.is_empty() {
            return Err(LogError::Invalid(format!(
                "{shown}: the log has no columns"
            )));
        }
        if rows == 0 {
            return Err(LogError::Invalid(format!("{shown}: the log has no rows")));
        }
        let names: Vec<String> = names.iter().map(|n| n.to_string()).collect();
        let (entries, directory) = layout(&names, rows).ok_or_else(|| {
            LogError::Invalid(format!(
                "{shown}: {} columns of {rows} rows need a zip64 archive (write the log whole)",
                names.len()
            ))
        })?;
        let (staged, file) = Staged::create(path, overwrite)?;
        let required = names.iter().map(|n| is_required(n)).collect();
        Ok(Self {
            file,
            staged,
            names,
            required,
            rows,
            entries,
            directory,
            written: Mutex::new(Vec::new()),
        })
    }

    /// Rows of the finished log.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Write the rows `row0..row0 + n` (`n` the length of every slice of `columns`, one per
    /// column in the order of [`NpzStream::create`]); each row is written once. Cells are
    /// checked as [`crate::write`] checks them, and the disk write of the block starts at once.
    pub fn write_rows(&self, row0: usize, columns: &[&[f64]]) -> Result<(), LogError> {
        let shown = self.staged.shown();
        if columns.len() != self.names.len() {
            return Err(LogError::Invalid(format!(
                "{shown}: {} columns given, the log has {}",
                columns.len(),
                self.names.len()
            )));
        }
        let n = columns.first().map_or(0, |c| c.len());
        if let Some((name, c)) = self.names.iter().zip(columns).find(|(_, c)| c.len() != n) {
            return Err(LogError::Invalid(format!(
                "{shown}: column `{name}` has {} rows in this block, `{}` has {n}",
                c.len(),
                self.names[0]
            )));
        }
        if row0.checked_add(n).is_none_or(|end| end > self.rows) {
            return Err(LogError::Invalid(format!(
                "{shown}: rows {row0}..{} are past the log's {} rows",
                row0.saturating_add(n),
                self.rows
            )));
        }
        for ((name, col), required) in self.names.iter().zip(columns).zip(&self.required) {
            if let Some(i) = col.iter().position(|v| !cell_ok(*required, *v)) {
                return Err(cell_not_allowed(shown, row0 + i + 1, name, col[i]));
            }
        }
        let mut crcs = Vec::with_capacity(columns.len());
        let mut bytes = Vec::with_capacity(8 * n);
        for (entry, col) in self.entries.iter().zip(columns) {
            bytes.clear();
            for v in *col {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
            let mut crc = crc32fast::Hasher::new();
            crc.update(&bytes);
            crcs.push(crc);
            write_at(&self.file, &bytes, entry.data + 8 * row0 as u64)
                .map_err(|e| self.staged.io(e))?;
        }
        start_writeback(&self.file);
        let mut written = self.written.lock().unwrap_or_else(|e| e.into_inner());
        written.push(Segment {
            row0,
            rows: n,
            crcs,
        });
        Ok(())
    }

    /// Write the members' headers and the archive's directory, flush the file to the disk and
    /// move it to its destination. Errors when some rows were never written (or twice).
    pub fn finish(self) -> Result<(), LogError> {
        let shown = self.staged.shown();
        let mut segments = self.written.into_inner().unwrap_or_else(|e| e.into_inner());
        segments.sort_by_key(|s| s.row0);
        let mut next = 0usize;
        for s in segments.iter().filter(|s| s.rows > 0) {
            if s.row0 != next {
                let what = if s.row0 > next {
                    format!("rows {next}..{} were never written", s.row0)
                } else {
                    format!("rows {}..{next} were written twice", s.row0)
                };
                return Err(LogError::Invalid(format!("{shown}: {what}")));
            }
            next = s.row0 + s.rows;
        }
        if next != self.rows {
            return Err(LogError::Invalid(format!(
                "{shown}: rows {next}..{} were never written",
                self.rows
            )));
        }
        let mut directory = Vec::new();
        for (c, entry) in self.entries.iter().enumerate() {
            let mut crc = crc32fast::Hasher::new();
            crc.update(&entry.npy_header);
            for s in &segments {
                crc.combine(&s.crcs[c]);
            }
            let crc = crc.finalize();
            // Checked by `layout`: every size, offset and length fits its field.
            let size = (entry.npy_header.len() + 8 * self.rows) as u32;
            let name_len = entry.member.len() as u16;
            let mut local = Vec::with_capacity(LOCAL_HEADER as usize + entry.member.len());
            put32(&mut local, 0x0403_4b50);
            put_member_fields(&mut local, crc, size, name_len);
            local.extend_from_slice(entry.member.as_bytes());
            local.extend_from_slice(&entry.npy_header);
            write_at(&self.file, &local, entry.offset).map_err(|e| self.staged.io(e))?;
            put32(&mut directory, 0x0201_4b50);
            put16(&mut directory, VERSION_MADE_BY);
            put_member_fields(&mut directory, crc, size, name_len);
            put16(&mut directory, 0); // comment
            put16(&mut directory, 0); // disk
            put16(&mut directory, 0); // internal attributes
            put32(&mut directory, EXTERNAL_ATTRIBUTES);
            put32(&mut directory, entry.offset as u32);
            directory.extend_from_slice(entry.member.as_bytes());
        }
        let members = self.entries.len() as u16;
        let directory_size = directory.len() as u32;
        put32(&mut directory, 0x0605_4b50);
        put16(&mut directory, 0); // this disk
        put16(&mut directory, 0); // the directory's disk
        put16(&mut directory, members);
        put16(&mut directory, members);
        put32(&mut directory, directory_size);
        put32(&mut directory, self.directory as u32);
        put16(&mut directory, 0); // comment
        write_at(&self.file, &directory, self.directory).map_err(|e| self.staged.io(e))?;
        self.staged.commit(self.file)
    }
}

/// Ask the kernel to start writing the file's dirty pages to the disk now, without waiting, so
/// that the final flush has little left to do (Linux; elsewhere the final flush does it all).
fn start_writeback(file: &File) {
    #[cfg(target_os = "linux")]
    {
        use std::os::fd::AsRawFd;
        // SAFETY: a plain system call on an open file descriptor, no memory passed.
        let _ =
            unsafe { libc::sync_file_range(file.as_raw_fd(), 0, 0, libc::SYNC_FILE_RANGE_WRITE) };
    }
    #[cfg(not(target_os = "linux"))]
    let _ = file;
}

/// Write all of `bytes` at `offset` in `file` (positioned, so threads can write at once).
fn write_at(file: &File, bytes: &[u8], offset: u64) -> std::io::Result<()> {
    #[cfg(unix)]
    {
        std::os::unix::fs::FileExt::write_all_at(file, bytes, offset)
    }
    #[cfg(windows)]
    {
        let mut done = 0usize;
        while done < bytes.len() {
            let n = std::os::windows::fs::FileExt::seek_write(
                file,
                &bytes[done..],
                offset + done as u64,
            )?;
            if n == 0 {
                return Err(std::io::ErrorKind::WriteZero.into());
            }
            done += n;
        }
        Ok(())
    }
}

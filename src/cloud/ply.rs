//! PLY reader and writer (ascii, binary little- and big-endian).
//!
//! Written here rather than taken from a crate: the PLY crates either lack
//! maintenance (`ply-rs`) or give errors without the place in the file, and
//! a reader that names the line or byte of a problem is what our users need.
//! Reads `vertex` (x, y, z; optional red/green/blue and nx/ny/nz, any numeric
//! type) and `face` (a list property `vertex_indices` or `vertex_index`;
//! polygons are fan-triangulated). Unknown properties and elements are
//! skipped, lists included.

use std::io::Write;
use std::path::Path;

use super::{PointCloud, TriangleMesh};
use crate::error::Location;
use crate::{Error, Result};

/// Largest element count accepted from a header; protects allocation.
const MAX_COUNT: usize = 1 << 31;

/// PLY body encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    /// Text.
    Ascii,
    /// Little-endian binary.
    BinaryLittleEndian,
    /// Big-endian binary (read only).
    BinaryBigEndian,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Scalar> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }
    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }
    fn is_integer(self) -> bool {
        !matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Debug, Clone)]
enum Property {
    Scalar {
        name: String,
        ty: Scalar,
    },
    List {
        name: String,
        count: Scalar,
        item: Scalar,
    },
}

impl Property {
    fn name(&self) -> &str {
        match self {
            Property::Scalar { name, .. } | Property::List { name, .. } => name,
        }
    }
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

#[derive(Debug)]
struct Header {
    encoding: PlyEncoding,
    elements: Vec<Element>,
    /// Byte offset of the body.
    body_offset: usize,
    /// Number of header lines (for ascii line numbers).
    header_lines: usize,
}

/// What a PLY file held that we care about.
#[derive(Debug, Default)]
struct PlyContent {
    points: Vec<[f32; 3]>,
    colors: Option<Vec<[f32; 3]>>,
    normals: Option<Vec<[f32; 3]>>,
    faces: Vec<[u32; 3]>,
}

fn parse_header(path: &Path, bytes: &[u8]) -> Result<Header> {
    let mut pos = 0usize;
    let mut line_no = 0usize;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    let perr = |line: usize, msg: String| Error::parse(path, Location::Line(line), msg);
    loop {
        let end = match bytes[pos..].iter().position(|&b| b == b'\n') {
            Some(e) => pos + e,
            None => {
                return Err(Error::parse(
                    path,
                    Location::Header,
                    "file ends before `end_header`",
                ))
            }
        };
        line_no += 1;
        let line = std::str::from_utf8(&bytes[pos..end])
            .map_err(|_| perr(line_no, "header is not text".into()))?
            .trim_end_matches('\r')
            .trim();
        pos = end + 1;
        if line_no == 1 {
            if line != "ply" {
                return Err(perr(1, format!("expected magic `ply`, found `{line}`")));
            }
            continue;
        }
        let mut words = line.split_whitespace();
        match words.next() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                encoding = Some(match words.next() {
                    Some("ascii") => PlyEncoding::Ascii,
                    Some("binary_little_endian") => PlyEncoding::BinaryLittleEndian,
                    Some("binary_big_endian") => PlyEncoding::BinaryBigEndian,
                    other => {
                        return Err(perr(line_no, format!("unknown format {:?}", other)));
                    }
                });
            }
            Some("element") => {
                let name = words
                    .next()
                    .ok_or_else(|| perr(line_no, "element without a name".into()))?;
                let count_s = words
                    .next()
                    .ok_or_else(|| perr(line_no, format!("element `{name}` without a count")))?;
                let count: usize = count_s.parse().map_err(|_| {
                    perr(
                        line_no,
                        format!("element `{name}` count `{count_s}` is not a number"),
                    )
                })?;
                if count > MAX_COUNT {
                    return Err(perr(line_no, format!("element count {count} is too large")));
                }
                elements.push(Element {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            Some("property") => {
                let el = elements
                    .last_mut()
                    .ok_or_else(|| perr(line_no, "property before any element".into()))?;
                let first = words.next().unwrap_or("");
                let prop = if first == "list" {
                    let c = words.next().and_then(Scalar::parse);
                    let i = words.next().and_then(Scalar::parse);
                    let name = words.next();
                    match (c, i, name) {
                        (Some(count), Some(item), Some(name)) if count.is_integer() => {
                            Property::List {
                                name: name.into(),
                                count,
                                item,
                            }
                        }
                        _ => return Err(perr(line_no, format!("bad list property `{line}`"))),
                    }
                } else {
                    let ty = Scalar::parse(first)
                        .ok_or_else(|| perr(line_no, format!("unknown property type `{first}`")))?;
                    let name = words
                        .next()
                        .ok_or_else(|| perr(line_no, "property without a name".into()))?;
                    Property::Scalar {
                        name: name.into(),
                        ty,
                    }
                };
                el.properties.push(prop);
            }
            Some("end_header") => break,
            Some(other) => {
                return Err(perr(line_no, format!("unknown header keyword `{other}`")));
            }
        }
    }
    let encoding =
        encoding.ok_or_else(|| Error::parse(path, Location::Header, "no `format` line"))?;
    // A row with no properties occupies no bytes, so nothing in the body can
    // bound its count: 2^31 such rows would be a 2^31-step loop on a 70-byte
    // request (#14). No writer emits them; refuse them up front.
    if let Some(el) = elements
        .iter()
        .find(|e| e.count > 0 && e.properties.is_empty())
    {
        return Err(Error::parse(
            path,
            Location::Header,
            format!(
                "element `{}` declares {} rows but no properties",
                el.name, el.count
            ),
        ));
    }
    Ok(Header {
        encoding,
        elements,
        body_offset: pos,
        header_lines: line_no,
    })
}

/// Where the fields we want live in an element's property list.
#[derive(Default)]
struct VertexSlots {
    xyz: [Option<usize>; 3],
    rgb: [Option<usize>; 3],
    normal: [Option<usize>; 3],
}

impl VertexSlots {
    fn of(el: &Element) -> VertexSlots {
        let mut s = VertexSlots::default();
        for (i, p) in el.properties.iter().enumerate() {
            if let Property::Scalar { name, .. } = p {
                let slot = match name.as_str() {
                    "x" => &mut s.xyz[0],
                    "y" => &mut s.xyz[1],
                    "z" => &mut s.xyz[2],
                    "red" | "r" => &mut s.rgb[0],
                    "green" | "g" => &mut s.rgb[1],
                    "blue" | "b" => &mut s.rgb[2],
                    "nx" | "normal_x" => &mut s.normal[0],
                    "ny" | "normal_y" => &mut s.normal[1],
                    "nz" | "normal_z" => &mut s.normal[2],
                    _ => continue,
                };
                *slot = Some(i);
            }
        }
        s
    }
}

fn all3(s: [Option<usize>; 3]) -> Option<[usize; 3]> {
    Some([s[0]?, s[1]?, s[2]?])
}

fn color_scale(el: &Element, idx: usize) -> f64 {
    match &el.properties[idx] {
        Property::Scalar { ty: Scalar::U8, .. } => 1.0 / 255.0,
        Property::Scalar {
            ty: Scalar::U16, ..
        } => 1.0 / 65535.0,
        _ => 1.0,
    }
}

/// Incremental consumer of an element's rows, shared by both encodings.
struct Collector<'a> {
    el: &'a Element,
    is_vertex: bool,
    is_face: bool,
    slots: VertexSlots,
    xyz: Option<[usize; 3]>,
    rgb: Option<[usize; 3]>,
    normal: Option<[usize; 3]>,
    face_prop: Option<usize>,
    scalars: Vec<f64>,
    list: Vec<f64>,
}

impl<'a> Collector<'a> {
    fn new(path: &Path, el: &'a Element) -> Result<Self> {
        let is_vertex = el.name == "vertex";
        let is_face = el.name == "face";
        let slots = VertexSlots::of(el);
        let xyz = all3(slots.xyz);
        if is_vertex && xyz.is_none() && el.count > 0 {
            return Err(Error::parse(
                path,
                Location::Header,
                "element `vertex` lacks one of x, y, z",
            ));
        }
        let face_prop = el.properties.iter().position(|p| {
            matches!(p, Property::List { .. })
                && (p.name() == "vertex_indices" || p.name() == "vertex_index")
        });
        Ok(Collector {
            el,
            is_vertex,
            is_face,
            rgb: all3(slots.rgb),
            normal: all3(slots.normal),
            slots,
            xyz,
            face_prop,
            scalars: vec![0.0; el.properties.len()],
            list: Vec::new(),
        })
    }

    /// Takes one parsed row: `scalars[i]` for scalar properties, `list` for the
    /// face list property (other lists are discarded by the caller).
    fn take_row(&mut self, out: &mut PlyContent, row: usize) -> std::result::Result<(), String> {
        let _ = &self.slots;
        if self.is_vertex {
            if let Some([x, y, z]) = self.xyz {
                out.points.push([
                    self.scalars[x] as f32,
                    self.scalars[y] as f32,
                    self.scalars[z] as f32,
                ]);
            }
            if let Some(rgb) = self.rgb {
                let s = color_scale(self.el, rgb[0]);
                out.colors.get_or_insert_with(Vec::new).push([
                    (self.scalars[rgb[0]] * s) as f32,
                    (self.scalars[rgb[1]] * s) as f32,
                    (self.scalars[rgb[2]] * s) as f32,
                ]);
            }
            if let Some(n) = self.normal {
                out.normals.get_or_insert_with(Vec::new).push([
                    self.scalars[n[0]] as f32,
                    self.scalars[n[1]] as f32,
                    self.scalars[n[2]] as f32,
                ]);
            }
        } else if self.is_face && self.face_prop.is_some() {
            let l = &self.list;
            if l.len() < 3 {
                return Err(format!(
                    "face {row} has {} vertices (need 3 or more)",
                    l.len()
                ));
            }
            let mut idx = Vec::with_capacity(l.len());
            for &v in l {
                if v < 0.0 || v > u32::MAX as f64 || v.fract() != 0.0 {
                    return Err(format!("face {row} has invalid vertex index {v}"));
                }
                idx.push(v as u32);
            }
            for k in 1..idx.len() - 1 {
                out.faces.push([idx[0], idx[k], idx[k + 1]]);
            }
        }
        Ok(())
    }
}

fn parse_ascii(path: &Path, header: &Header, bytes: &[u8]) -> Result<PlyContent> {
    let body = std::str::from_utf8(&bytes[header.body_offset..]).map_err(|e| {
        Error::parse(
            path,
            Location::Byte((header.body_offset + e.valid_up_to()) as u64),
            "ascii body is not valid UTF-8",
        )
    })?;
    let mut lines = body
        .lines()
        .enumerate()
        .map(|(i, l)| (i + header.header_lines + 1, l))
        .filter(|(_, l)| !l.trim().is_empty());
    let mut out = PlyContent::default();
    for el in &header.elements {
        let mut c = Collector::new(path, el)?;
        for row in 0..el.count {
            let (line_no, line) = lines.next().ok_or_else(|| {
                Error::parse(
                    path,
                    Location::Element {
                        kind: static_kind(&el.name),
                        index: row,
                    },
                    format!(
                        "file ends after {row} of {} `{}` elements (truncated?)",
                        el.count, el.name
                    ),
                )
            })?;
            let perr = |m: String| Error::parse(path, Location::Line(line_no), m);
            let mut toks = line.split_ascii_whitespace();
            let mut next_num = |what: &str| -> Result<f64> {
                let t = toks
                    .next()
                    .ok_or_else(|| perr(format!("too few values: missing `{what}`")))?;
                t.parse::<f64>()
                    .map_err(|_| perr(format!("`{what}`: `{t}` is not a number")))
            };
            c.list.clear();
            for (pi, p) in el.properties.iter().enumerate() {
                match p {
                    Property::Scalar { name, .. } => c.scalars[pi] = next_num(name)?,
                    Property::List { name, .. } => {
                        let n = next_num(name)?;
                        if n < 0.0 || n.fract() != 0.0 || n > 1e6 {
                            return Err(perr(format!("`{name}`: bad list length {n}")));
                        }
                        let keep = Some(pi) == c.face_prop;
                        for _ in 0..n as usize {
                            let v = next_num(name)?;
                            if keep {
                                c.list.push(v);
                            }
                        }
                    }
                }
            }
            if toks.next().is_some() {
                return Err(perr(format!(
                    "more values than the {} properties of `{}`",
                    el.properties.len(),
                    el.name
                )));
            }
            c.take_row(&mut out, row).map_err(perr)?;
        }
    }
    Ok(out)
}

fn static_kind(name: &str) -> &'static str {
    match name {
        "vertex" => "vertex",
        "face" => "face",
        _ => "element",
    }
}

fn read_scalar(b: &[u8], ty: Scalar, le: bool) -> f64 {
    macro_rules! rd {
        ($t:ty, $n:expr) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&b[..$n]);
            (if le {
                <$t>::from_le_bytes(a)
            } else {
                <$t>::from_be_bytes(a)
            }) as f64
        }};
    }
    match ty {
        Scalar::I8 => b[0] as i8 as f64,
        Scalar::U8 => b[0] as f64,
        Scalar::I16 => rd!(i16, 2),
        Scalar::U16 => rd!(u16, 2),
        Scalar::I32 => rd!(i32, 4),
        Scalar::U32 => rd!(u32, 4),
        Scalar::F32 => rd!(f32, 4),
        Scalar::F64 => rd!(f64, 8),
    }
}

fn parse_binary(path: &Path, header: &Header, bytes: &[u8], le: bool) -> Result<PlyContent> {
    let mut pos = header.body_offset;
    let mut out = PlyContent::default();
    for el in &header.elements {
        // Cheap sanity bound before allocating: every row needs at least
        // its fixed-size part.
        let min_row: usize = el
            .properties
            .iter()
            .map(|p| match p {
                Property::Scalar { ty, .. } => ty.size(),
                Property::List { count, .. } => count.size(),
            })
            .sum();
        // Checked before anything is reserved for the element (#14: the
        // vertex reservation used to come first).
        let mut c = Collector::new(path, el)?;
        let remaining = bytes.len() - pos;
        if el.count > remaining / min_row.max(1) {
            return Err(Error::parse(
                path,
                Location::Byte(pos as u64),
                format!(
                    "header promises {} `{}` elements ({} bytes at least) but only {remaining} bytes remain (truncated?)",
                    el.count,
                    el.name,
                    el.count.saturating_mul(min_row)
                ),
            ));
        }
        if el.name == "vertex" {
            out.points.reserve(el.count);
        }
        for row in 0..el.count {
            c.list.clear();
            for (pi, p) in el.properties.iter().enumerate() {
                let need = |pos: usize, n: usize| -> Result<()> {
                    if pos + n > bytes.len() {
                        Err(Error::parse(
                            path,
                            Location::Byte(pos as u64),
                            format!(
                                "file ends inside `{}` element {row} of {} (truncated)",
                                el.name, el.count
                            ),
                        ))
                    } else {
                        Ok(())
                    }
                };
                match p {
                    Property::Scalar { ty, .. } => {
                        need(pos, ty.size())?;
                        c.scalars[pi] = read_scalar(&bytes[pos..], *ty, le);
                        pos += ty.size();
                    }
                    Property::List { count, item, name } => {
                        need(pos, count.size())?;
                        let n = read_scalar(&bytes[pos..], *count, le);
                        if n < 0.0 {
                            return Err(Error::parse(
                                path,
                                Location::Byte(pos as u64),
                                format!("`{name}`: negative list length {n}"),
                            ));
                        }
                        pos += count.size();
                        let n = n as usize;
                        need(pos, n.saturating_mul(item.size()))?;
                        if Some(pi) == c.face_prop {
                            for k in 0..n {
                                c.list.push(read_scalar(
                                    &bytes[pos + k * item.size()..],
                                    *item,
                                    le,
                                ));
                            }
                        }
                        pos += n * item.size();
                    }
                }
            }
            c.take_row(&mut out, row)
                .map_err(|m| Error::parse(path, Location::Byte(pos as u64), m))?;
        }
    }
    Ok(out)
}

fn parse(path: &Path, bytes: &[u8]) -> Result<PlyContent> {
    let header = parse_header(path, bytes)?;
    match header.encoding {
        PlyEncoding::Ascii => parse_ascii(path, &header, bytes),
        PlyEncoding::BinaryLittleEndian => parse_binary(path, &header, bytes, true),
        PlyEncoding::BinaryBigEndian => parse_binary(path, &header, bytes, false),
    }
}

/// Parses PLY bytes into a point cloud (the `vertex` element). `path` is
/// used in error messages only.
///
/// # Errors
/// [`Error::Parse`] with the line (ascii) or byte offset (binary) of the
/// first problem: bad header, truncated body, non-numeric field, count
/// mismatch.
pub fn parse_cloud(path: &Path, bytes: &[u8]) -> Result<PointCloud> {
    let c = parse(path, bytes)?;
    Ok(PointCloud {
        points: c.points,
        colors: c.colors,
        normals: c.normals,
    })
}

/// Parses PLY bytes into a triangle mesh (`vertex` and `face`).
///
/// # Errors
/// As [`parse_cloud`], plus out-of-range face indices.
pub fn parse_mesh(path: &Path, bytes: &[u8]) -> Result<TriangleMesh> {
    let c = parse(path, bytes)?;
    let mesh = TriangleMesh {
        vertices: c.points,
        faces: c.faces,
    };
    mesh.validate(path)?;
    Ok(mesh)
}

/// Writes a cloud (and, if given, faces) as PLY. Binary output uses
/// little-endian `float` coordinates, `uchar` colours and `float` normals.
///
/// # Errors
/// Whatever the writer returns.
pub fn write<W: Write + ?Sized>(
    w: &mut W,
    cloud: &PointCloud,
    faces: &[[u32; 3]],
    encoding: PlyEncoding,
) -> std::io::Result<()> {
    let enc = match encoding {
        PlyEncoding::Ascii => "ascii",
        PlyEncoding::BinaryLittleEndian => "binary_little_endian",
        PlyEncoding::BinaryBigEndian => "binary_big_endian",
    };
    writeln!(w, "ply\nformat {enc} 1.0\ncomment written by scantag")?;
    writeln!(w, "element vertex {}", cloud.points.len())?;
    writeln!(w, "property float x\nproperty float y\nproperty float z")?;
    if cloud.normals.is_some() {
        writeln!(w, "property float nx\nproperty float ny\nproperty float nz")?;
    }
    if cloud.colors.is_some() {
        writeln!(
            w,
            "property uchar red\nproperty uchar green\nproperty uchar blue"
        )?;
    }
    if !faces.is_empty() {
        writeln!(w, "element face {}", faces.len())?;
        writeln!(w, "property list uchar int vertex_indices")?;
    }
    writeln!(w, "end_header")?;
    let to_u8 = |c: f32| (c.clamp(0.0, 1.0) * 255.0).round() as u8;
    for i in 0..cloud.points.len() {
        let p = cloud.points[i];
        let n = cloud.normals.as_ref().map(|n| n[i]);
        let c = cloud.colors.as_ref().map(|c| c[i]);
        match encoding {
            PlyEncoding::Ascii => {
                // `{}` on f32 prints the shortest string that round-trips.
                write!(w, "{} {} {}", p[0], p[1], p[2])?;
                if let Some(n) = n {
                    write!(w, " {} {} {}", n[0], n[1], n[2])?;
                }
                if let Some(c) = c {
                    write!(w, " {} {} {}", to_u8(c[0]), to_u8(c[1]), to_u8(c[2]))?;
                }
                writeln!(w)?;
            }
            PlyEncoding::BinaryLittleEndian | PlyEncoding::BinaryBigEndian => {
                let le = encoding == PlyEncoding::BinaryLittleEndian;
                let f = |w: &mut W, v: f32| {
                    w.write_all(&if le { v.to_le_bytes() } else { v.to_be_bytes() })
                };
                for v in p {
                    f(w, v)?;
                }
                if let Some(n) = n {
                    for v in n {
                        f(w, v)?;
                    }
                }
                if let Some(c) = c {
                    w.write_all(&[to_u8(c[0]), to_u8(c[1]), to_u8(c[2])])?;
                }
            }
        }
    }
    for f in faces {
        match encoding {
            PlyEncoding::Ascii => writeln!(w, "3 {} {} {}", f[0], f[1], f[2])?,
            _ => {
                let le = encoding == PlyEncoding::BinaryLittleEndian;
                w.write_all(&[3u8])?;
                for &v in f {
                    let v = v as i32;
                    w.write_all(&if le { v.to_le_bytes() } else { v.to_be_bytes() })?;
                }
            }
        }
    }
    Ok(())
}

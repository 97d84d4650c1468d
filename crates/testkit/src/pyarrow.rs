//! Parquet files read by pyarrow (Apache Arrow's C++ reader), an implementation
//! independent of the Rust crate that writes them: what each file holds, as JSON.
//!
//! Key decision: doubles come back as the hex of their bit patterns, taken from
//! pyarrow's own buffers, so no value passes through a Python float and NaN
//! payloads, -0 and the last bit compare exactly. pyarrow comes from
//! `crates/motorlab/tests/requirements.txt` (`cargo xtask setup` installs it into
//! `target/xtask/venv`, whose python3 [`crate::tools`] finds first); without it a
//! test fails and says how to install it.

use std::path::Path;
use std::process::Stdio;

use serde_json::Value;

use crate::tools;

const INSTALL: &str =
    "run `cargo xtask setup` (it installs pyarrow==26.0.1 into target/xtask/venv)";

const SCRIPT: &str = r#"
import json, struct, sys
import pyarrow as pa
import pyarrow.parquet as pq

def bits(chunked):
    out = []
    for chunk in chunked.chunks:
        assert chunk.null_count == 0, "a null in a DOUBLE column"
        data = chunk.buffers()[1].to_pybytes()[chunk.offset * 8:(chunk.offset + len(chunk)) * 8]
        out += ["%016x" % b for b in struct.unpack("<%dQ" % len(chunk), data)]
    return out

files = []
for path in sys.argv[1:]:
    f = pq.ParquetFile(path)
    meta = f.metadata
    table = f.read()
    columns = {}
    for field in table.schema:
        col = table.column(field.name)
        columns[field.name] = bits(col) if pa.types.is_float64(field.type) else col.to_pylist()
    files.append({
        "pyarrow": pa.__version__,
        "row_groups": [meta.row_group(i).num_rows for i in range(meta.num_row_groups)],
        "rows": meta.num_rows,
        "arrow_types": {fld.name: str(fld.type) for fld in table.schema},
        "nullable": {fld.name: fld.nullable for fld in table.schema},
        "physical": {f.schema.column(i).name: f.schema.column(i).physical_type for i in range(meta.num_columns)},
        "compression": sorted({meta.row_group(i).column(j).compression
                               for i in range(meta.num_row_groups) for j in range(meta.num_columns)}),
        "metadata": {k.decode(): v.decode() for k, v in (meta.metadata or {}).items()},
        "columns": columns,
    })
print(json.dumps(files))
"#;

/// What pyarrow saw in each file, or the test fails with how to install it.
pub fn read(paths: &[&Path]) -> Vec<Value> {
    let probe = tools::command("python3")
        .args(["-c", "import pyarrow.parquet"])
        .stdout(Stdio::null())
        .output();
    match probe {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "pyarrow is not installed for python3 ({}): {INSTALL}",
            String::from_utf8_lossy(&o.stderr).trim()
        ),
        Err(e) => panic!("python3 does not run ({e}): {INSTALL}"),
    }
    let out = tools::command("python3")
        .arg("-c")
        .arg(SCRIPT)
        .args(paths)
        .output()
        .expect("python3 runs");
    assert!(
        out.status.success(),
        "pyarrow could not read the files:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("the script prints a JSON list")
}

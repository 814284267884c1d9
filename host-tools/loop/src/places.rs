//! Cube places written as text — a list `"x,y;x,y;…"` or a grid `"X0:X1:NX,Y0:Y1:NY"`
//! (metres, the task's table frame) — parsed and checked against the table: the one
//! reading of `a3 eval`/`a3 verify`'s `--places`/`--grid` and a sweep's `eval.grid`.

/// `--places "x,y;x,y;…"`: finite places on the table, at most `max`.
pub fn parse_places(s: &str, max: usize) -> Result<Vec<[f32; 2]>, String> {
    let mut out = Vec::new();
    for (k, item) in s
        .split(';')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .enumerate()
    {
        let xy: Vec<&str> = item.split(',').map(str::trim).collect();
        if xy.len() != 2 {
            return Err(format!("place {k} `{item}`: write a place as x,y (metres)"));
        }
        let v = |t: &str| {
            t.parse::<f32>()
                .map_err(|e| format!("place {k} `{item}`: {e}"))
        };
        let p = [v(xy[0])?, v(xy[1])?];
        crate::plant::check_place(&format!("place {k}"), p).map_err(|e| e.to_string())?;
        out.push(p);
    }
    if out.is_empty() {
        return Err("no place given: write \"x,y;x,y;…\" (metres)".into());
    }
    if out.len() > max {
        return Err(format!("{} places: at most {max}", out.len()));
    }
    Ok(out)
}

/// `--grid "X0:X1:NX,Y0:Y1:NY"`: NX × NY places (both ends included), on the table.
pub fn parse_grid(s: &str, max: usize) -> Result<Vec<[f32; 2]>, String> {
    let axes: Vec<&str> = s.split(',').map(str::trim).collect();
    if axes.len() != 2 {
        return Err(format!(
            "`{s}`: write the grid as X0:X1:NX,Y0:Y1:NY (metres, counts)"
        ));
    }
    let mut ax = Vec::new();
    for (name, a) in ["x", "y"].iter().zip(&axes) {
        let f: Vec<&str> = a.split(':').map(str::trim).collect();
        if f.len() != 3 {
            return Err(format!("{name} axis `{a}`: write it as FROM:TO:COUNT"));
        }
        let lo: f32 = f[0]
            .parse()
            .map_err(|e| format!("{name} axis `{a}`: {e}"))?;
        let hi: f32 = f[1]
            .parse()
            .map_err(|e| format!("{name} axis `{a}`: {e}"))?;
        let n: usize = f[2]
            .parse()
            .map_err(|e| format!("{name} axis `{a}`: {e}"))?;
        if n == 0 || (n == 1 && lo != hi) {
            return Err(format!(
                "{name} axis `{a}`: COUNT must be ≥ 1 (1 only when FROM = TO)"
            ));
        }
        ax.push((lo, hi, n));
    }
    let n = ax[0].2.saturating_mul(ax[1].2);
    if n > max {
        return Err(format!(
            "{} × {} = {n} places: at most {max}",
            ax[0].2, ax[1].2
        ));
    }
    let at = |(lo, hi, n): (f32, f32, usize), i: usize| {
        if n == 1 {
            lo
        } else {
            lo + (hi - lo) * i as f32 / (n - 1) as f32
        }
    };
    let mut out = Vec::with_capacity(n);
    for i in 0..ax[0].2 {
        for j in 0..ax[1].2 {
            let p = [at(ax[0], i), at(ax[1], j)];
            crate::plant::check_place(&format!("grid place ({i}, {j})"), p)
                .map_err(|e| e.to_string())?;
            out.push(p);
        }
    }
    Ok(out)
}

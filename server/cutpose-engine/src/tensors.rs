//! Pure tensor plumbing: checking requests against a graph's declared inputs, and merging
//! requests along the batch axis and splitting the results again.

use cutpose_core::engine::{EngineError, NamedTensors, Tensor};
use cutpose_core::formats::{ElementType, TensorInfo};
use ndarray::{ArrayD, ArrayViewD, Axis, Slice};

fn shape_text(shape: &[usize]) -> String {
    format!("[{}]", shape.iter().map(usize::to_string).collect::<Vec<_>>().join(","))
}

/// Checks `inputs` against the declared ones (names, element types, ranks, static dims) and
/// returns them in declared order, with the batch size (axis 0 of the first input; 1 for a
/// scalar input).
pub(crate) fn validate(
    model: &str,
    declared: &[TensorInfo],
    inputs: NamedTensors,
) -> Result<(Vec<Tensor>, usize), EngineError> {
    let bad = |reason: String| EngineError::BadInput { model: model.to_string(), reason };
    let names = || declared.iter().map(|t| t.to_string()).collect::<Vec<_>>().join(", ");
    let mut slots: Vec<Option<Tensor>> = vec![None; declared.len()];
    for (name, tensor) in inputs {
        let Some(i) = declared.iter().position(|d| d.name == name) else {
            return Err(bad(format!("unknown input '{name}' (the model takes {})", names())));
        };
        if slots[i].is_some() {
            return Err(bad(format!("input '{name}' given twice")));
        }
        let want = &declared[i];
        let got = tensor.element_type();
        if got != want.dtype {
            return Err(bad(format!("input '{name}' must be {}, got {got}", want.dtype)));
        }
        let shape = tensor.shape();
        if shape.len() != want.shape.len() {
            return Err(bad(format!(
                "input '{name}' must have rank {} ({want}), got shape {}",
                want.shape.len(),
                shape_text(shape)
            )));
        }
        for (axis, (d, w)) in shape.iter().zip(&want.shape).enumerate() {
            if let Some(w) = w
                && d != w
            {
                return Err(bad(format!(
                    "input '{name}' axis {axis} must be {w} ({want}), got shape {}",
                    shape_text(shape)
                )));
            }
        }
        slots[i] = Some(tensor);
    }
    let mut ordered = Vec::with_capacity(slots.len());
    for (slot, want) in slots.into_iter().zip(declared) {
        ordered.push(slot.ok_or_else(|| bad(format!("missing input {want}")))?);
    }
    let rows = ordered.first().and_then(|t| t.shape().first().copied()).unwrap_or(1);
    if ordered.iter().any(|t| t.shape().first().copied().unwrap_or(1) != rows) {
        let shapes: Vec<String> = ordered.iter().map(|t| shape_text(t.shape())).collect();
        return Err(bad(format!("inputs disagree on the batch size: {}", shapes.join(", "))));
    }
    Ok((ordered, rows))
}

/// Whether two requests can share a run: same element types and the same shape after axis 0.
pub(crate) fn same_item_shapes(a: &[Tensor], b: &[Tensor]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            x.element_type() == y.element_type() && !x.shape().is_empty() && x.shape()[1..] == y.shape()[1..]
        })
}

fn cat<T: Clone>(views: &[ArrayViewD<'_, T>]) -> Option<ArrayD<T>> {
    ndarray::concatenate(Axis(0), views).ok()
}

/// Concatenates the same input of several requests along axis 0 (`None` when they differ).
pub(crate) fn concat(parts: &[&Tensor]) -> Option<Tensor> {
    match parts.first()? {
        Tensor::F32(_) => {
            let v: Option<Vec<_>> = parts.iter().map(|t| t.as_f32().map(|a| a.view())).collect();
            cat(&v?).map(Tensor::F32)
        }
        Tensor::I64(_) => {
            let v: Option<Vec<_>> =
                parts.iter().map(|t| if let Tensor::I64(a) = t { Some(a.view()) } else { None }).collect();
            cat(&v?).map(Tensor::I64)
        }
        Tensor::I32(_) => {
            let v: Option<Vec<_>> =
                parts.iter().map(|t| if let Tensor::I32(a) = t { Some(a.view()) } else { None }).collect();
            cat(&v?).map(Tensor::I32)
        }
    }
}

fn rows_of<T: Clone>(a: &ArrayD<T>, start: usize, end: usize) -> ArrayD<T> {
    a.slice_axis(Axis(0), Slice::from(start..end)).to_owned()
}

/// Splits merged outputs back into one set per request (`rows[i]` batch rows each); `None`
/// when an output's axis 0 is not the merged batch.
pub(crate) fn split(outputs: &NamedTensors, rows: &[usize]) -> Option<Vec<NamedTensors>> {
    let total: usize = rows.iter().sum();
    if outputs.iter().any(|(_, t)| t.shape().first() != Some(&total)) {
        return None;
    }
    let mut parts = Vec::with_capacity(rows.len());
    let mut start = 0;
    for &n in rows {
        let end = start + n;
        parts.push(
            outputs
                .iter()
                .map(|(name, t)| {
                    let piece = match t {
                        Tensor::F32(a) => Tensor::F32(rows_of(a, start, end)),
                        Tensor::I64(a) => Tensor::I64(rows_of(a, start, end)),
                        Tensor::I32(a) => Tensor::I32(rows_of(a, start, end)),
                    };
                    (name.clone(), piece)
                })
                .collect(),
        );
        start = end;
    }
    Some(parts)
}

/// Zeros of a declared input: dynamic axes become 1 (batch), or the model's input height
/// and width on axes 2 and 3 of an image input.
pub(crate) fn zeros_for(info: &TensorInfo, input_h: usize, input_w: usize) -> Tensor {
    let rank = info.shape.len();
    let dims: Vec<usize> = info
        .shape
        .iter()
        .enumerate()
        .map(|(axis, d)| match (d, axis) {
            (Some(d), _) => *d,
            (None, 2) if rank == 4 => input_h,
            (None, 3) if rank == 4 => input_w,
            (None, _) => 1,
        })
        .collect();
    match info.dtype {
        ElementType::I64 => Tensor::I64(ArrayD::zeros(dims)),
        ElementType::I32 => Tensor::I32(ArrayD::zeros(dims)),
        _ => Tensor::F32(ArrayD::zeros(dims)),
    }
}

#[cfg(test)]
mod tests {
    use ndarray::{ArrayD, IxDyn};

    use super::*;

    fn images() -> Vec<TensorInfo> {
        vec![TensorInfo {
            name: "images".into(),
            dtype: ElementType::F32,
            shape: vec![None, Some(3), Some(8), Some(8)],
        }]
    }

    fn f32s(shape: &[usize], start: f32) -> Tensor {
        let n: usize = shape.iter().product();
        Tensor::F32(
            ArrayD::from_shape_vec(IxDyn(shape), (0..n).map(|i| start + i as f32).collect()).expect("shape"),
        )
    }

    fn reason(r: Result<(Vec<Tensor>, usize), EngineError>) -> String {
        match r {
            Err(EngineError::BadInput { reason, .. }) => reason,
            other => panic!("expected BadInput, got {other:?}"),
        }
    }

    #[test]
    fn accepts_a_dynamic_batch() {
        let (ordered, rows) =
            validate("m", &images(), vec![("images".into(), f32s(&[5, 3, 8, 8], 0.0))]).expect("valid");
        assert_eq!(rows, 5);
        assert_eq!(ordered.len(), 1);
    }

    #[test]
    fn refuses_wrong_name_dtype_rank_and_dim() {
        let r = reason(validate("m", &images(), vec![("image".into(), f32s(&[1, 3, 8, 8], 0.0))]));
        assert!(r.contains("unknown input 'image'") && r.contains("images float32[?,3,8,8]"), "{r}");
        let r = reason(validate(
            "m",
            &images(),
            vec![("images".into(), Tensor::I64(ArrayD::zeros(vec![1, 3, 8, 8])))],
        ));
        assert!(r.contains("must be float32, got int64"), "{r}");
        let r = reason(validate("m", &images(), vec![("images".into(), f32s(&[3, 8, 8], 0.0))]));
        assert!(r.contains("rank 4"), "{r}");
        let r = reason(validate("m", &images(), vec![("images".into(), f32s(&[1, 3, 8, 9], 0.0))]));
        assert!(r.contains("axis 3 must be 8"), "{r}");
        let r = reason(validate("m", &images(), vec![]));
        assert!(r.contains("missing input images"), "{r}");
    }

    #[test]
    fn concat_then_split_round_trips() {
        let a = f32s(&[1, 2, 3], 0.0);
        let b = f32s(&[2, 2, 3], 100.0);
        assert!(same_item_shapes(std::slice::from_ref(&a), std::slice::from_ref(&b)));
        let merged = concat(&[&a, &b]).expect("same item shape");
        assert_eq!(merged.shape(), &[3, 2, 3]);
        let parts = split(&vec![("y".to_string(), merged)], &[1, 2]).expect("batch axis");
        assert_eq!(parts[0][0].1, a);
        assert_eq!(parts[1][0].1, b);
    }

    #[test]
    fn different_item_shapes_do_not_merge() {
        let a = f32s(&[1, 2, 3], 0.0);
        let b = f32s(&[1, 2, 4], 0.0);
        assert!(!same_item_shapes(std::slice::from_ref(&a), std::slice::from_ref(&b)));
        assert!(concat(&[&a, &b]).is_none());
        let labels = Tensor::I64(ArrayD::zeros(vec![1, 2, 3]));
        assert!(!same_item_shapes(std::slice::from_ref(&a), std::slice::from_ref(&labels)));
    }

    #[test]
    fn split_refuses_outputs_without_the_batch_axis() {
        assert!(split(&vec![("y".to_string(), f32s(&[4], 0.0))], &[1, 2]).is_none());
    }

    #[test]
    fn zeros_fill_dynamic_axes() {
        let info = TensorInfo {
            name: "images".into(),
            dtype: ElementType::F32,
            shape: vec![None, Some(3), None, None],
        };
        assert_eq!(zeros_for(&info, 480, 640).shape(), &[1, 3, 480, 640]);
    }
}

//! mmdeploy RTMDet: `dets` [B, N, 5] (x1, y1, x2, y2, score in input pixels) and
//! `labels` [B, N]; NMS is already inside the graph.

use super::{DecodeError, DetectorContext, Object, f32_output};
use crate::boxes::{BBox, Detection};
use crate::engine::{NamedTensors, output};

pub(super) fn decode(
    outputs: &NamedTensors,
    b: usize,
    ctx: &DetectorContext<'_>,
) -> Result<Vec<Object>, DecodeError> {
    let format = ctx.format;
    let dets = f32_output(outputs, "dets", format)?;
    let labels = output(outputs, "labels")
        .ok_or_else(|| DecodeError { format, reason: "missing output 'labels'".to_string() })?
        .to_f32();
    if dets.ndim() != 3
        || dets.shape()[2] != 5
        || b >= dets.shape()[0]
        || labels.shape() != &dets.shape()[..2]
    {
        return Err(DecodeError {
            format,
            reason: format!("dets {:?} and labels {:?} don't match", dets.shape(), labels.shape()),
        });
    }
    let mut objects = Vec::new();
    for (i, row) in dets.index_axis(ndarray::Axis(0), b).outer_iter().enumerate() {
        let label = labels[[b, i]];
        if row[4] > ctx.nms.conf && row[4].is_finite() && label >= 0.0 && objects.len() < ctx.nms.max_det {
            objects.push(Object {
                detection: Detection {
                    bbox: BBox { x1: row[0], y1: row[1], x2: row[2], y2: row[3] },
                    score: row[4],
                    class_id: label as usize,
                    index: i,
                },
                keypoints: Vec::new(),
                mask: None,
            });
        }
    }
    Ok(objects)
}

#[cfg(test)]
mod tests {
    use ndarray::{Array2, Array3};

    use super::super::{DetectorContext, decode_detector};
    use crate::boxes::NmsParams;
    use crate::engine::Tensor;
    use crate::formats::ModelFormat;
    use crate::preprocess::Placement;

    #[test]
    fn rtmdet_boxes_scale_back_without_offset() {
        let mut dets = Array3::<f32>::zeros((1, 2, 5));
        for (c, v) in [10.0, 20.0, 110.0, 220.0, 0.8].iter().enumerate() {
            dets[[0, 0, c]] = *v;
        }
        dets[[0, 1, 4]] = 0.01;
        let labels = Array2::<i64>::from_elem((1, 2), 0);
        let outputs = vec![
            ("dets".to_string(), Tensor::F32(dets.into_dyn())),
            ("labels".to_string(), Tensor::I64(labels.into_dyn())),
        ];
        let p = Placement::keep_ratio_bottom_right(640, 480, 320, 320);
        let nms = NmsParams::default();
        let ctx = DetectorContext {
            format: ModelFormat::Rtmdet,
            placement: &p,
            image_w: 640,
            image_h: 480,
            nms: &nms,
            num_keypoints: 0,
            input_size: (320, 320),
        };
        let objs = decode_detector(&outputs, 0, &ctx).expect("decodes");
        assert_eq!(objs.len(), 1);
        let b = objs[0].detection.bbox;
        assert_eq!((b.x1, b.y1, b.x2, b.y2), (20.0, 40.0, 220.0, 440.0));
    }
}

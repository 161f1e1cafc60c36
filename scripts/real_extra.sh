# The phase-3 real recordings of issue 12 (sourced by general_model_data.sh and
# general_model_eval.sh): public test files of event-camera libraries, not committed here (sources
# in docs/results.md, "Real backgrounds of phase 3"), looked for in $EXTRA. Six train; two are held
# out (test_real_extra and the dry SR list: a DVS128 and an ATIS).
EXTRA=${EXTRA:-data/real_extra}
extra_train=(prophesee_vga_person_evt3.raw prophesee_gen3_blob_evt2.raw
  prophesee_gen3_sparklers_evt2.raw dvs128_stripes.npy dvs128_garfield.npy dvs128_flip.npy)
extra_test=(dvs128_building.npy atis_rotating.aedat4)

from setuptools import find_packages, setup

PACKAGE = 'ici_selfcalib'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
        (f'share/{PACKAGE}/config', ['config/selfcalib.yaml']),
        (f'share/{PACKAGE}/launch', ['launch/selfcalib.launch.py']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ici maintainers',
    maintainer_email='maintainers@ici.invalid',
    description='Camera intrinsics from fundamental matrices (simplified Kruppa equations from the SVD of F), published as CameraInfo.',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={'console_scripts': [
        'ici_selfcalib = ici_selfcalib.node:main',
        'ici_selfcalib_managed = ici_selfcalib.managed:main',
    ]},
)
